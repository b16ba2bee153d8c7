"""The `mjdrive` command: the parser (main), its subcommands (commands, train_commands,
reproduce_commands), options generated from config dataclasses (config) and the argument checks
(arg_types). The top layer: it may import every other one."""
