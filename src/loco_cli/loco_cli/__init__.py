"""The ``loco`` command line: one entry point, subcommands in :mod:`loco_cli.commands`."""
