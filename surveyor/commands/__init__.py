"""Sub-commands of ``surveyor``; each module has ``register(subparsers)``."""
