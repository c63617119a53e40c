"""`rkbcal lab`: the lab readings (a thin click layer over rkbcal.lab)."""

from __future__ import annotations

import click

from ..case import DEFAULT_MEASURAND, MEASURANDS
from ..lab import DEFAULT_SPREAD
from ..limits import MAX_SPREAD
from ..util import fmt_num
from .common import Finite, echo_footer
from .grammar import Command, echo_json, json_option


@click.command("lab", cls=Command)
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
@click.option(
    "--measurand",
    type=click.Choice(list(MEASURANDS)),
    default=DEFAULT_MEASURAND,
    show_default=True,
    help="Which fit of each traced flank is the repose reading: 'whole', the paper's line through the whole "
    "boundary; 'band', 15-85 %% of the apex height. The fragment states it as lab.measurand.",
)
@json_option
def lab_cmd(inputs, out_dir, spread, measurand, as_json):
    """Lab readings (one CSV per test, see docs/lab.md) -> summary table and a case fragment.
    --json: the summary table (summary.csv's rows), the photographs' repose readings, the set-up, the
    case fragment, the notes and the files.

    \b
    Examples:
      rkbcal lab cases/lab-example --out lab-out
      rkbcal lab cases/lab-example/repose_1.csv cases/lab-example/repose_2.csv --measurand band
    """
    from ..lab import analyse_lab

    out = analyse_lab(list(inputs), out_dir, spread=spread, measurand=measurand)
    if as_json:
        from dataclasses import asdict

        echo_json(
            {
                "inputs": [str(p) for p in out.inputs],
                "n_readings": len(out.readings),
                "summary": out.summary,
                "repose": out.repose,
                "setup": asdict(out.setup) if out.setup is not None else None,
                "spread": out.spread,
                "measurand": measurand,
                "fragment": out.fragment,
                "notes": out.notes,
                "files": out.files,
            }
        )
        return
    click.echo(f"lab: {len(out.inputs)} file(s), {len(out.readings)} readings")
    click.echo(f"{'quantity':<24} {'pair':<13} {'mean':>10} {'sd':>9} {'n':>4} {'95% CI':>21} unit")
    for r in out.summary.itertuples():
        ci = f"{fmt_num(r.ci95_low)}..{fmt_num(r.ci95_high)}"
        click.echo(f"{r.quantity:<24} {r.pair:<13} {fmt_num(r.mean):>10} {fmt_num(r.sd):>9} {r.n:>4} {ci:>21} {r.unit}")
    if out.setup is not None:
        st = out.setup
        fill = f"{st.bean_count} beans" if st.bean_count is not None else f"{(st.fill_mass or 0.0) * 1e3:g} g of beans"
        click.echo(f"set-up: tube {st.tube_diameter * 1e3:g} x {st.tube_height * 1e3:g} mm (inner), {fill}")
    echo_footer(out.notes, out.files)


def register(main) -> None:
    main.add_command(lab_cmd)
