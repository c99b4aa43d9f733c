"""AgileX Scout-Mini base driver: CAN protocol V2 (DBC + cantools), safety core, emulator, Zenoh node."""
