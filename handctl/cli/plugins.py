"""``handctl plugins``: the backends and input modalities found through entry points."""

from __future__ import annotations

from typing import TYPE_CHECKING

import typer

from handctl.cli.common import JsonOpt
from handctl.cli.output import Output

if TYPE_CHECKING:
    from rich.console import Console

app = typer.Typer(help="Backends and input modalities installed as plugins.", no_args_is_help=True)


@app.command("list")
def list_plugins(json_out: JsonOpt = False) -> None:
    """List every plugin with its distribution, version and status (ok or the error)."""
    from handctl.plugins import GROUPS, autoload_enabled, discover

    infos = [p for kind in GROUPS for p in discover(kind)]
    rows = [p.to_json() for p in infos]

    def render(console: Console) -> None:
        from rich.table import Table

        table = Table(title="handctl plugins" + ("" if autoload_enabled() else " (autoload off)"))
        for col in ("name", "kind", "distribution", "version", "status"):
            table.add_column(col)
        for r in rows:
            status = r["status"] if r["status"] == "ok" else f"[red]{r['status']}[/]"
            table.add_row(r["name"], r["kind"], r["distribution"], r["version"], status)
        console.print(table)

    Output(json_out).result(rows, render)
