"""Printing helpers shared by the click modules."""

from __future__ import annotations

import math

import click


def num(v, fmt: str = ".4g", nan: str = "nan") -> str:
    """A number for the terminal; anything else as text."""
    try:
        v = float(v)
    except (TypeError, ValueError):
        return str(v)
    return nan if math.isnan(v) else format(v, fmt)


def progress(done: int, total: int, result: dict, label: str = "") -> None:
    """One stderr line per finished simulation."""
    angle = result.get("repose_angle")
    shown = f"{angle:.2f} deg" if isinstance(angle, (int, float)) else "-"
    tail = " (cached)" if result.get("cached") else ""
    msg = f" {result.get('message')}" if result.get("status") != "ok" and result.get("message") else ""
    label = f"{label} " if label else ""
    click.echo(f"[{done}/{total}] {label}{result.get('status')} {shown} job {result.get('job_id')}{tail}{msg}",
               err=True)
