"""What ``jdem data show`` prints: a readable description of a measured-data file."""

from __future__ import annotations

import textwrap

from jdem.data.format import COORDINATE_UNITS, OBSERVABLES, MeasuredData


def _range(a) -> str:
    return f"{a.min():.4g}" if a.min() == a.max() else f"{a.min():.4g} .. {a.max():.4g}"


def summary(data: MeasuredData, values: bool = False) -> str:
    """A readable description of ``data`` (what ``jdem data show`` prints)."""

    def item(label, text):
        return textwrap.fill(text, 100, initial_indent=f"{label:<11}", subsequent_indent=" " * 11)

    lines = [
        item("title:", data.title),
        item("source:", data.source),
        item("synthetic:", "yes" if data.synthetic else "no (measured)"),
    ]
    if data.truth is not None:
        lines.append(
            item("truth:", ", ".join(f"{k} = {v:g}" for k, v in sorted(data.truth.items())))
        )
    if data.scene is not None:
        first = (data.scene.strip().splitlines() or [""])[0]
        lines.append(item("scene:", first + (" ..." if "\n" in data.scene.strip() else "")))
    if data.notes:
        lines.append(item("notes:", data.notes))
    lines.append(f"series ({len(data.series)}):")
    for key, s in data.series.items():
        at = f" at t = {s.time:g} s" if s.time is not None else ""
        if s.at is not None:
            place = OBSERVABLES[s.observable].parameter
            value = f"{s.at:g}" if isinstance(s.at, float) else "[{:g}, {:g})".format(*s.at)
            at += f", at {value} m ({place})"
        lines.append(f"  {key}: {s.observable} against {s.coordinate_name}{at}, {len(s)} points")
        si_units = OBSERVABLES[s.observable].units
        for label, arr, units, scale, si in (
            (
                s.coordinate_name,
                s.coordinate,
                s.coordinate_units,
                s.coordinate_scale,
                COORDINATE_UNITS[s.coordinate_name],
            ),
            ("value", s.value, s.units, s.value_scale, si_units),
            ("sigma", s.sigma, s.units, s.value_scale, si_units),
        ):
            scaled = f"; in {si}: × {scale}" if scale is not None else ""
            lines.append(f"    {label:<6} {_range(arr)} [{units}]{scaled}")
        if s.source and s.source != data.source:
            lines.append(
                textwrap.fill(
                    s.source, 100, initial_indent="    source: ", subsequent_indent=" " * 12
                )
            )
        if values:
            lines.append(f"    {s.coordinate_name:>12} {'value':>12} {'sigma':>12}")
            lines += [
                f"    {c:12.6g} {v:12.6g} {e:12.6g}"
                for c, v, e in zip(s.coordinate, s.value, s.sigma, strict=True)
            ]
    return "\n".join(lines)
