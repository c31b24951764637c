"""``handctl plugins``: the backends and input modalities found through entry points."""

from __future__ import annotations

from typing import TYPE_CHECKING, Annotated, Any

import typer

from handctl.cli.common import JsonOpt
from handctl.cli.output import Output

if TYPE_CHECKING:
    from rich.console import Console

    from handctl.plugins import PluginInfo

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


@app.command("show")
def show_plugin(
    name: Annotated[str, typer.Argument(help="A plugin's name, as `handctl plugins list` shows.")],
    json_out: JsonOpt = False,
) -> None:
    """Show one plugin: where it comes from, its status, and a modality's --option keys
    (type, default, what each is; "undeclared" for a modality that declares none)."""
    from handctl.errors import HandctlError
    from handctl.plugins import GROUPS, discover

    key = name.strip().lower()
    infos = [p for kind in GROUPS for p in discover(kind) if p.name == key]
    if not infos:
        known = sorted({p.name for kind in GROUPS for p in discover(kind)})
        raise HandctlError(f"no plugin named {name!r}; installed: {', '.join(known) or 'none'}")
    rows = [_details(p) for p in infos]

    def render(console: Console) -> None:
        from rich.table import Table

        for r in rows:
            console.print(
                f"[bold]{r['name']}[/] ({r['kind']}) from {r['distribution']} {r['version']}: "
                + (r["status"] if r["status"] == "ok" else f"[red]{r['status']}[/]")
            )
            if r["summary"]:
                console.print(r["summary"])
            if r["kind"] != "modality" or r["status"] != "ok":
                continue
            if r["options"] is None:
                console.print("--option keys: undeclared (passed to it unchecked)")
                continue
            table = Table(title="--option keys", title_justify="left")
            for col in ("key", "type", "default", "what"):
                table.add_column(col)
            for o in r["options"]:
                default = "-" if o["default"] is None else str(o["default"])
                default = "required" if o["required"] else default
                table.add_row(o["key"], o["type"], default, o["help"])
            console.print(table if r["options"] else "--option keys: none (it takes no options)")

    # A list, as `plugins list` prints: a backend and a modality may share a name.
    Output(json_out).result(rows, render)


def _details(info: PluginInfo) -> dict[str, Any]:
    """``plugins list``'s row of ``info`` with its summary and (a modality's) declared
    options: None when it declares none, a list of ``key``/``type``/``default``/``required``/
    ``help`` otherwise."""
    obj = info.obj
    options: list[dict[str, Any]] | None = None
    specs = getattr(obj, "option_specs", None) if info.kind == "modality" else None
    if specs is not None:
        options = [
            {
                "key": k,
                "type": getattr(spec.type, "__name__", repr(spec.type)),
                # JSON as it is when it can be (a number, a flag), else as text (a Path)
                "default": spec.default
                if spec.default is None or isinstance(spec.default, bool | int | float | str)
                else str(spec.default),
                "required": spec.required,
                "help": spec.help,
            }
            for k, spec in specs.items()
        ]
    summary = getattr(obj, "summary", "") if info.kind == "modality" and obj is not None else ""
    return {**info.to_json(), "summary": summary, "options": options}
