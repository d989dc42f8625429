"""One module per `softbend` subcommand; each defines `register(subparsers)`."""
