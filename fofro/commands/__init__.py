"""One module per ``fofro`` subcommand group; each has ``register(subparsers)``."""
