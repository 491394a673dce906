"""Plain (non-Lightning) subcommands of the feax CLI, one module each."""
