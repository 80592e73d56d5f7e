"""CLI sub-commands, one module per topic, each with ``register(subparsers)``.

Shared helpers for commands live in :mod:`bonnbot_opt.commands._common`.
"""
