"""EZREAL services: one package per role, each a pure core plus a thin Zenoh node."""
