"""The handctl command line (typer); see :mod:`handctl.cli.app`."""
