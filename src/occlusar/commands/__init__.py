"""One module per CLI command; each defines `command` (a click command). Discovered by occlusar.cli."""
