"""CLI subcommands. Each module defines ``register(subparsers)`` adding one or more subcommands
whose handler is ``args.func(args) -> int``; handlers call one library function each."""
