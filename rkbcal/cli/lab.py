"""`rkbcal lab`: the lab readings (a thin click layer over rkbcal.lab)."""

from __future__ import annotations

import click

from ..lab import DEFAULT_SPREAD
from ..limits import MAX_SPREAD
from ..util import fmt_num
from .common import Finite, echo_footer


@click.command("lab")
@click.argument("inputs", metavar="LAB_DIR_OR_CSVS", nargs=-1, required=True, type=click.Path())
@click.option(
    "--out",
    "out_dir",
    default="lab-out",
    show_default=True,
    type=click.Path(file_okay=False),
    help="Output folder (summary.csv, readings.csv, repose.csv, case-fragment.toml, dimensions.png).",
)
@click.option(
    "--spread",
    default=DEFAULT_SPREAD,
    show_default=True,
    type=Finite(min=0, max=MAX_SPREAD, min_open=True),
    help="Suggested factor levels: mean -/+ SPREAD sd of the readings.",
)
def lab_cmd(inputs, out_dir, spread):
    """Lab readings (one CSV per test, see docs/lab.md) -> summary table and a case fragment."""
    from ..lab import analyse_lab

    out = analyse_lab(list(inputs), out_dir, spread=spread)
    click.echo(f"lab: {len(out.inputs)} file(s), {len(out.readings)} readings")
    click.echo(f"{'quantity':<24} {'pair':<13} {'mean':>10} {'sd':>9} {'n':>4} {'95% CI':>21} unit")
    for r in out.summary.itertuples():
        ci = f"{fmt_num(r.ci95_low)}..{fmt_num(r.ci95_high)}"
        click.echo(f"{r.quantity:<24} {r.pair:<13} {fmt_num(r.mean):>10} {fmt_num(r.sd):>9} {r.n:>4} {ci:>21} {r.unit}")
    if out.setup is not None:
        st = out.setup
        fill = f"{st.bean_count} beans" if st.bean_count is not None else f"{st.fill_mass * 1e3:g} g of beans"
        click.echo(f"set-up: tube {st.tube_diameter * 1e3:g} x {st.tube_height * 1e3:g} mm (inner), {fill}")
    echo_footer(out.notes, out.files)


def register(main) -> None:
    main.add_command(lab_cmd)
