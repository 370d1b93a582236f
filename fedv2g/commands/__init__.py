"""Subcommands of the `fedv2g` CLI; each module defines `register(subparsers)`."""
