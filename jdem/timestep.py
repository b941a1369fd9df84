"""The time step of a scene: stability limits of its laws, ``dt = "auto"``, the output stride,
and the warnings about conditions that run but deserve attention (see jdem.stability)."""

from __future__ import annotations

import math

import numpy as np

from jdem import stability
from jdem.schema import SceneError
from jdem.system import GRAVEL, ROTATION, WATER_WOOD_DRAG
from jdem.terms import BY_NAME


def speed_scale(cfg, centre, velocity) -> float:
    """Fastest impact speed the scene can reach [m/s]: free fall from the top plus v0."""
    drop = float(np.max(centre[:, 2])) + cfg["domain"]["length"] * abs(
        math.sin(math.radians(cfg["slope_deg"]))
    )
    v0 = float(np.max(np.linalg.norm(velocity, axis=1), initial=0))
    return max(math.sqrt(v0**2 + 2 * cfg["gravity"] * drop), 1e-3)


def _share(pair: str) -> float:
    """m_eff / m and r_eff / r of a contact between equal particles: 1/2 for a particle pair,
    1 against a fixed wall or pillar."""
    return 0.5 if BY_NAME[pair].partner == "particle" else 1.0


def _wood_share(pair: str, logs, gravel_mass) -> tuple[float, float]:
    """Effective mass [kg] and radius [m] of the stiffest mode of a log contact, for the
    lightest log: all its S chain spheres pressing on a flat partner at once, a translation
    on S springs (m / S; its rocking modes are softer), or a hit at a chain end, one spring
    on the end's effective mass 1 / (1/m + r^2 / I1) (at least m / 4); in series with the
    lightest partner."""
    r_end = np.abs(logs["offsets"][..., 2]).max(1)
    m_end = 1.0 / (1.0 / logs["mass"] + r_end**2 / logs["inertia"][:, 0])
    m = float(np.minimum(logs["mass"] / logs["present"].sum(1), m_end).min())
    r = float(logs["radius"].min())
    partner = BY_NAME[pair].kinds[-1]
    if partner == "gravel" and BY_NAME[pair].partner == "particle":
        m_g = float(gravel_mass.min())
        return m * m_g / (m + m_g), 0.5 * r
    if partner == "wood":
        return 0.5 * m, 0.5 * r
    return m, r


def _log_drag(water, r_water, m_water, logs, v_scale) -> stability.Limit:
    """The water-log drag's limit (:func:`jdem.stability.log_drag_limit`): the lightest water
    particle against the log of the smallest mass per water contact, at the largest r_bar
    and the speed scale."""
    r_w = float(r_water.max())
    axis = 2.0 * np.abs(logs["offsets"][..., 2]).max(1)
    n = stability.waters_on_log(logs["radius"], axis, r_w)
    k = int(np.argmin(logs["mass"] / np.maximum(n, 4.0)))
    r_bar = 0.5 * (r_w + float(logs["radius"].max()))
    m_w = float(m_water.min())
    dt = stability.log_drag_limit(
        water["eta_g"], water["rho_w"], r_bar, v_scale, m_w, float(logs["mass"][k]), float(n[k])
    )
    return stability.Limit(
        "water-wood drag",
        dt,
        f"eta_g={water['eta_g']:g}, quadratic drag at {v_scale:.3g} m/s, water mass "
        f"{m_w:.4g} kg against a log of {float(logs['mass'][k]):.4g} kg met by {n[k]:.3g} "
        f"water particles",
    )


def limits(cfg, raw_contact, law, radius, kind, mass, centre, v_scale, terms, logs=None):
    """Every stability limit of the scene's laws (a list of jdem.stability.Limit);
    ``logs``: the host arrays of :func:`jdem.placement.place_logs`, or None."""
    out = []
    gravel = kind == GRAVEL
    for pair, c in raw_contact.items():
        if pair in terms and pair.startswith("wood-"):
            m_eff, r_eff = _wood_share(pair, logs, mass[gravel])
            out += stability.gravel_limits(pair, c, law, m_eff, r_eff, v_scale, ROTATION in terms)
    if gravel.any():
        m_min = float(mass[gravel].min())
        r_min = float(radius[gravel].min())
        for pair, c in raw_contact.items():
            if pair not in terms or pair.startswith("wood-"):
                continue
            m_eff, r_eff = m_min * _share(pair), r_min * _share(pair)
            out += stability.gravel_limits(pair, c, law, m_eff, r_eff, v_scale, ROTATION in terms)
    if WATER_WOOD_DRAG in terms:
        out.append(_log_drag(cfg["water"], radius[~gravel], mass[~gravel], logs, v_scale))
    if (~gravel).any():
        wet = ~gravel
        depth = float(np.ptp(centre[wet, 2]) + 2 * radius[wet].max())
        r_g = float(radius[gravel].max()) if gravel.any() else 0.0
        out += stability.water_limits(
            cfg["water"],
            float(radius[wet].min()),
            float(mass[wet].min()),
            r_g,
            v_scale,
            depth,
            gravel.any(),
        )
    return out


MAX_STEPS = 10**9
"""Most time steps a run may take (a scene asking for more has a dt or duration typo)."""


def choose_dt(cfg, limit: stability.Limit) -> float:
    """The scene's dt [s]: ``dt_safety`` x the limit for "auto", else the given dt, checked."""
    if not limit.dt > 0:
        raise SceneError(
            f"the stable time step of the {limit.term} contact is {limit.dt:.3g} s "
            f"({limit.detail}): its stiffness is out of proportion to the particle masses"
        )
    if cfg["dt"] == "auto":
        if not np.isfinite(limit.dt):
            raise SceneError(
                "dt = 'auto': the scene has no contact law to set a time step; give dt"
            )
        return cfg["dt_safety"] * limit.dt
    dt = cfg["dt"]
    if cfg["dt_check"] and dt > limit.dt:
        raise SceneError(
            f"dt = {dt!r}: above the stable limit {limit.dt:.4g} s of the "
            f"{limit.term} contact ({limit.detail}); use dt <= {limit.dt:.4g} "
            f'or dt = "auto"'
        )
    return dt


def _spacing(cfg, dt: float) -> tuple[int, float, str]:
    """(steps per frame, frames the duration holds, how the spacing was given)."""
    duration = cfg["duration"]
    if cfg["output_stride"] is not None:
        stride = cfg["output_stride"]
        return stride, duration / (stride * dt), f"output_stride = {stride} steps of {dt:.4g} s"
    interval = cfg["output_interval"] or duration / 50
    given = "output_interval" if cfg["output_interval"] else "duration / 50"
    stride = max(1, round(interval / dt))
    if round(interval / dt) < 1:  # frames every step: the interval is below dt / 2
        return stride, duration / dt, f"one step of dt = {dt:.4g} s ({given} < dt / 2)"
    # Counting intervals, not rounded strides: the stride rounding (< dt / 2 per frame) must
    # not add a frame (0.2 s at 0.01 s is 20 frames, whatever dt).
    return stride, duration / interval, f"{given} = {interval:.4g} s"


def output_frames(cfg, dt: float) -> tuple[int, int, str | None]:
    """(steps per frame, frames to record, a warning or None) for the scene's output and dt.

    The run ends at the first frame at or after ``duration``; a duration shorter than one
    frame is an error (the run would go on to the first frame), one that is not a whole
    number of frames gets a warning naming the time the run ends at.
    """
    stride, frames, given = _spacing(cfg, dt)
    duration = cfg["duration"]
    if frames < 1 - 1e-6:
        raise SceneError(
            f"duration = {duration!r} s: shorter than one output frame ({given}); the run "
            f"would go on to the first frame at t = {stride * dt:.4g} s. Give a shorter "
            f"output interval, e.g. output_interval = {duration / 10:.3g}"
        )
    n_frames = math.ceil(frames - 1e-6)
    if n_frames * stride > MAX_STEPS:
        raise SceneError(
            f"duration = {duration!r} s at dt = {dt:.4g} s is {n_frames * stride:.3g} steps, "
            f"more than {MAX_STEPS:.0e}: check dt and duration"
        )
    warning = None
    if n_frames - frames > 1e-6:
        warning = (
            f"duration = {duration!r} s is not a whole number of output frames ({given}): "
            f"the run ends at the next frame, t = {n_frames * stride * dt:.6g} s"
        )
    return stride, n_frames, warning


def warnings(cfg, raw_contact, law, radius, kind, mass, v_scale, dt, terms, precision):
    """Conditions that run but deserve the user's attention (printed by the CLI)."""
    out = []
    gravel = kind == GRAVEL
    if gravel.any() and law == "linear":
        for pair, c in raw_contact.items():
            if pair in terms and not pair.startswith("wood-"):
                heaviest = np.argmax(mass[gravel])
                m = float(mass[gravel][heaviest]) * _share(pair)
                msg = stability.overlap_warning(
                    pair,
                    stability.linear_peak_overlap(m, c["kn"], v_scale),
                    float(radius[gravel][heaviest]),
                )
                if msg:
                    out.append(msg)
    if precision == "float32":
        extent = max(cfg["domain"]["length"], cfg["domain"]["width"], cfg["domain"]["height"])
        slowest = stability.float32_resolution(dt, extent)
        if slowest > stability.RESOLUTION_WARNING * v_scale:
            out.append(
                f"precision = 'float32': with dt = {dt:.3g} s a position step resolves "
                f"only speeds above {slowest:.3g} m/s at x = {extent:g} m "
                f"({slowest / v_scale:.1%} of the speed scale {v_scale:.3g} m/s); slow "
                f"motion is rounded away, use precision = 'float64'"
            )
    return out
