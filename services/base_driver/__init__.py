"""Base driver: the Scout-Mini CAN driver (scout/) and the simulated robot in MuJoCo worlds (sim/)."""
