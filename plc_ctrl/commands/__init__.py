"""The ``plc`` subcommands (floor 5): each reads its arguments, calls down, prints."""
