"""`ezreal bench <name>` modules; each exposes register(subparsers) and prints figures (--json: one
JSON object of named figures)."""
