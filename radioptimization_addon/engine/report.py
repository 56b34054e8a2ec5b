"""Report v1 (design.md §3): the machine-readable JSON and a human-readable HTML page beside it.

The JSON's field names are fixed by the contract; more may be added. The HTML shows the pictures, a
table of goals (asked, achieved, met), the variables before and after, and the power saved against the
baseline.
"""

from __future__ import annotations

import html
import json
import math

from .problem import UNITS
from .results import GoalResult, VariableResult

REPORT_VERSION = 1
SECONDS_KEYS = ("extract", "form_factors", "solve", "optimize", "total")


def _clean(value):
    """JSON-safe: numpy scalars/arrays to Python, non-finite floats to None."""
    if isinstance(value, dict):
        return {str(k): _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    if hasattr(value, "tolist"):
        return _clean(value.tolist())
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    return value


def variable_rows(variables: list[VariableResult]) -> list[dict]:
    """Report v1 ``variables``: object, variable, before, after, min, max, unit."""
    return [{"object": v.object, "variable": v.variable, "before": v.before, "after": v.value, "min": v.min,
             "max": v.max, "unit": v.unit} for v in variables]


def goal_rows(goals: list[GoalResult]) -> list[dict]:
    """Report v1 ``constraints``: each design goal asked against achieved (``satisfied``: within 1%)."""
    return [g.as_dict() for g in goals]


def build_report(*, input_name: str, blender_version: str, elements: int, seconds: dict, baseline: dict,
                 result: dict | None, objects: dict, variables: list, constraints: list,
                 warnings: list | None = None, extra: dict | None = None) -> dict:
    """Assemble report v1. ``baseline``/``result``: {objective, terms, power_W, ...}; ``objects``: per object
    stats of the result state; ``variables``: [{object, variable, before, after, min, max}];
    ``constraints``: [{objects, quantity, stat, op, value, achieved, satisfied}]."""
    rep = {
        "version": REPORT_VERSION,
        "blender_version": blender_version,
        "input": input_name,
        "elements": int(elements),
        "seconds": {k: float(seconds.get(k, 0.0)) for k in SECONDS_KEYS},
        "units": dict(UNITS),
        "baseline": baseline,
        "result": result if result is not None else dict(baseline, iterations=0, converged=True,
                                                         method="solve-only", history=[]),
        "objects": objects,
        "variables": variables,
        "constraints": constraints,
        "warnings": list(warnings or []),
    }
    if extra:
        rep.update(extra)
    return _clean(rep)


def dumps(report: dict) -> str:
    return json.dumps(report, indent=2, sort_keys=False) + "\n"


def _fmt(v, digits=4):
    if v is None:
        return "–"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, (int, float)):
        return f"{v:.{digits}g}"
    if isinstance(v, list):
        return "(" + ", ".join(_fmt(x, 3) for x in v) + ")"
    return html.escape(str(v))


def report_html(report: dict, pictures: dict[str, str] | None = None, title: str | None = None) -> str:
    """A self-contained HTML page (pictures linked by relative path)."""
    pictures = pictures or {}
    base, res = report["baseline"], report["result"]
    saved = None
    if base.get("power_W"):
        saved = 1.0 - res["power_W"] / base["power_W"]
    rows_goals = "".join(
        f"<tr><td>{html.escape(', '.join(c['objects']))}</td><td>{c['stat']} {c['quantity']}</td>"
        f"<td>{html.escape(c['op'])} {_fmt(c['value'])} {UNITS.get(c['quantity'], '')}</td>"
        f"<td>{_fmt(c['achieved'])}</td><td class={'ok' if c['satisfied'] else 'bad'}>"
        f"{'met' if c['satisfied'] else 'not met'}</td></tr>"
        for c in report["constraints"]
    )
    rows_vars = "".join(
        f"<tr><td>{html.escape(v['object'])}</td><td>{v['variable']}</td><td>{_fmt(v['before'])}</td>"
        f"<td>{_fmt(v['after'])}</td><td>{_fmt(v.get('min'))} – {_fmt(v.get('max'))}</td></tr>"
        for v in report["variables"]
    )
    rows_terms = "".join(
        f"<tr><td>{html.escape(k)}</td><td>{_fmt(base['terms'].get(k))}</td><td>{_fmt(v)}</td></tr>"
        for k, v in res.get("terms", {}).items()
    )
    rows_obj = "".join(
        f"<tr><td>{html.escape(name)}</td><td>{_fmt(o['area_m2'])}</td><td>{_fmt(o['illuminance_avg_lx'])}</td>"
        f"<td>{_fmt(o['illuminance_min_lx'])}</td><td>{_fmt(o['illuminance_max_lx'])}</td>"
        f"<td>{_fmt(o['luminance_avg_cd_m2'])}</td><td>{_fmt(o.get('brightness_avg_bril'))}</td></tr>"
        for name, o in report["objects"].items()
    )

    def img(key, caption):
        if key not in pictures:
            return ""
        return (f"<figure><img src='{html.escape(pictures[key])}' alt='{html.escape(caption)}'>"
                f"<figcaption>{html.escape(caption)}</figcaption></figure>")

    pics = "".join([
        img("before_radiosity", "Before: radiosity"), img("after_radiosity", "After: radiosity"),
        img("before_illuminance", "Before: illuminance (lx)"), img("after_illuminance", "After: illuminance (lx)"),
        img("convergence", "Convergence of the objective"),
    ])
    title = title or f"Radioptimization report: {report['input']}"
    power_line = (f"Total power {_fmt(base.get('power_W'))} W → {_fmt(res.get('power_W'))} W"
                  + (f" ({saved:+.1%} saved)" if saved is not None else ""))
    return f"""<!doctype html>
<html><head><meta charset="utf-8"><title>{html.escape(title)}</title>
<style>
body {{ font-family: sans-serif; margin: 2em; max-width: 1200px; }}
table {{ border-collapse: collapse; margin: 1em 0; }} td, th {{ border: 1px solid #ccc; padding: 4px 8px; }}
th {{ background: #f0f0f0; }} .ok {{ color: #080; }} .bad {{ color: #b00; font-weight: bold; }}
figure {{ display: inline-block; margin: 0.5em; }} img {{ max-width: 560px; }}
</style></head><body>
<h1>{html.escape(title)}</h1>
<p>{report['elements']} elements · method {html.escape(str(res.get('method')))} · {res.get('iterations', 0)}
iterations · converged: {_fmt(res.get('converged'))} · {report['seconds']['total']:.1f} s · Blender
{html.escape(report['blender_version'])}</p>
<p><b>{power_line}</b>. Objective {_fmt(base.get('objective'))} → {_fmt(res.get('objective'))}.</p>
{pics}
<h2>Design goals</h2>
<table><tr><th>objects</th><th>quantity</th><th>asked</th><th>achieved</th><th></th></tr>{rows_goals}</table>
<h2>Variables</h2>
<table><tr><th>object</th><th>variable</th><th>before</th><th>after</th><th>bounds</th></tr>{rows_vars}</table>
<h2>Objective terms</h2>
<table><tr><th>term</th><th>baseline</th><th>result</th></tr>{rows_terms}</table>
<h2>Objects (result)</h2>
<table><tr><th>object</th><th>area m²</th><th>E avg lx</th><th>E min lx</th><th>E max lx</th><th>L avg cd/m²</th>
<th>P avg bril</th></tr>{rows_obj}</table>
</body></html>
"""
