"""Registry of ``loco`` subcommands.

Each module listed in :data:`COMMAND_MODULES` exposes

- ``NAME: str``: the subcommand as typed (``loco NAME``),
- ``HELP: str``: one line for ``loco --help``,
- ``add_arguments(parser: argparse.ArgumentParser) -> None``,
- ``run(args: argparse.Namespace) -> int``: the exit code.

Add a subcommand by writing its module here and appending it to the tuple; the order is
the order in ``loco --help``. Modules are imported when ``loco`` starts, so keep their
top-level imports light (import ROS, numpy and friends inside ``run``).
"""

COMMAND_MODULES: tuple[str, ...] = (
    "loco_cli.commands.offline",
    "loco_cli.commands.run",
    "loco_cli.commands.report",
    "loco_cli.commands.bag",
    "loco_cli.commands.topic",
    "loco_cli.commands.compare",
    "loco_cli.commands.sweep",
    "loco_cli.commands.bench",
    "loco_cli.commands.env",
)
