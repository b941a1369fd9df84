"""Critical time step of the explicit scheme and host-side health checks.

Every contact law present in a scene contributes a limit; the smallest wins.
For a spring k on a reduced mass m with damping ratio zeta, velocity Verlet is
stable for dt < (2/omega)(sqrt(1 + zeta^2) - zeta), omega = sqrt(k/m). A pure
dashpot c on mass m (explicit in the half-step velocity) needs dt < 2 m / c.
Nonlinear laws (Hertz, water pressure) use their tangent stiffness at the
largest overlap the scene can reach, estimated from the fastest impact
(free fall from the top of the domain plus the initial speed) and, for water,
the load at the bottom of the deepest water block.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from jdem.params import WATER_BULK_MODULUS

WATER_CONTACTS = 6.0
"""Pressure contacts assumed per water particle (couples p_i across contacts) [-]."""

ROTATION_MASS_FACTOR = 2.0 / 7.0
"""Effective tangential mass of a solid sphere with rotation, m_t = (2/7) m* [-]."""

PRESSURE_FORCE_COEFF = 0.9675 * 0.7256 * np.pi
"""f = C E q^3 / r for an equal water pair (docs/MODEL.md §3: C ~ 2.2) [-]."""


@dataclasses.dataclass(frozen=True)
class Limit:
    """One stability limit: the law that sets it, dt_crit [s], and how it was estimated."""

    term: str
    dt: float
    detail: str


def spring_limit(k, m, zeta):
    """Critical step of a damped linear oscillator under velocity Verlet [s]."""
    omega = np.sqrt(k / m)
    return 2.0 / omega * (np.sqrt(1.0 + zeta**2) - zeta)


def dashpot_limit(c, m):
    """Critical step of an explicit dashpot c [N s/m] on mass m [kg] [s]."""
    return np.inf if c <= 0 else 2.0 * m / c


def hertz_peak_overlap(m, r, e_star, v):
    """Peak overlap of a Hertz impact at speed v [m] (energy balance)."""
    return (15.0 * m * v**2 / (16.0 * e_star * np.sqrt(r))) ** 0.4


def water_peak_overlap(m, r, modulus, v, load):
    """Largest water overlap [m]: impact at speed v, or static ``load`` [N] on one contact."""
    impact = (m * v**2 * r / (0.5 * PRESSURE_FORCE_COEFF * modulus)) ** 0.25
    static = (load * r / (PRESSURE_FORCE_COEFF * modulus)) ** (1.0 / 3.0)
    return max(impact, static)


def water_stiffness(q, r, modulus):
    """Tangent stiffness of the equal-pair pressure law at overlap q [N/m]."""
    return 3.0 * PRESSURE_FORCE_COEFF * modulus * q**2 / r


def gravel_limits(name, cp, law, m_eff, r_eff, v_scale, rotation):
    """Limits of one gravel contact pair; cp holds plain floats."""
    if law == "hertz":
        e_star = cp["youngs"] / (2.0 * (1.0 - cp["poisson"] ** 2))
        g_star = cp["youngs"] / (4.0 * (2.0 - cp["poisson"]) * (1.0 + cp["poisson"]))
        q = hertz_peak_overlap(m_eff, r_eff, e_star, v_scale)
        kn = 2.0 * e_star * np.sqrt(r_eff * q)
        kt = 8.0 * g_star * np.sqrt(r_eff * q)
        how = f"Hertz tangent stiffness at peak overlap {q:.3g} m"
    else:
        kn, kt, how = cp["kn"], cp["kt"], "linear spring"
    out = [
        Limit(
            f"{name} normal",
            spring_limit(kn, m_eff, cp["zeta_n"]),
            f"{how}, k_n={kn:.4g} N/m, m*={m_eff:.4g} kg, zeta_n={cp['zeta_n']}",
        )
    ]
    if kt > 0 and cp["mu"] > 0:
        m_t = m_eff * (ROTATION_MASS_FACTOR if rotation else 1.0)
        out.append(
            Limit(
                f"{name} tangential",
                spring_limit(kt, m_t, cp["zeta_t"]),
                f"k_t={kt:.4g} N/m, m_t={m_t:.4g} kg, zeta_t={cp['zeta_t']}",
            )
        )
    return out


def water_limits(water, r_w, m_w, r_g_max, v_scale, depth, has_gravel):
    """Limits of the water laws: pressure stiffness, eta_w damping, eta_g drag."""
    modulus = water["s_E"] * WATER_BULK_MODULUS
    load = water["rho_w"] * 9.81 * depth * (2.0 * r_w) ** 2
    q = water_peak_overlap(0.5 * m_w, r_w, modulus, v_scale, load)
    k = WATER_CONTACTS * water_stiffness(q, r_w, modulus)
    c = WATER_CONTACTS * water["eta_w"] * np.pi * r_w**2
    zeta = c / (2.0 * np.sqrt(k * m_w))
    out = [
        Limit(
            "water pressure",
            spring_limit(k, m_w, zeta),
            f"tangent stiffness {k:.4g} N/m at overlap {q:.3g} m x {WATER_CONTACTS:g} contacts, "
            f"s_E={water['s_E']:g}, m={m_w:.4g} kg",
        )
    ]
    out.append(
        Limit(
            "water damping",
            dashpot_limit(c, m_w),
            f"eta_w={water['eta_w']:g} N s/m^3 on {WATER_CONTACTS:g} contacts",
        )
    )
    if has_gravel:
        r_bar = 0.5 * (r_w + r_g_max)
        out.append(
            Limit(
                "water-gravel drag",
                drag_limit(water["eta_g"], water["rho_w"], r_bar, v_scale, m_w),
                f"eta_g={water['eta_g']:g}, quadratic drag at {v_scale:.3g} m/s on "
                f"{WATER_CONTACTS:g} contacts",
            )
        )
    return out


def drag_limit(eta_g, rho_w, r_bar, u, m, contacts=WATER_CONTACTS):
    """Step bound of explicit quadratic drag f = -b u|u|, b = 0.5 eta_g rho_w pi r_bar^2 [s].

    On ``contacts`` aligned contacts the half-step relative velocity becomes
    u' = u (1 - dt contacts b |u| / m); |u| does not grow while dt <= 2 m / (contacts b |u|),
    twice the bound of the tangent dashpot c = 2 b |u|.
    """
    b = 0.5 * eta_g * rho_w * np.pi * r_bar**2
    return dashpot_limit(contacts * b * u, m)


def waters_on_log(radius, axis_length, r_w):
    """Water particles that can touch a log at once [-]: the surface of the capsule their
    centres lie on (the log's capsule of radius R, axis length l, grown by r_w) over a water
    particle's share of it, (2 r_w)^2."""
    reach = radius + r_w
    return (2.0 * np.pi * reach * axis_length + 4.0 * np.pi * reach**2) / (2.0 * r_w) ** 2


def log_drag_limit(eta_g, rho_w, r_bar, u, m_water, m_log, n_water):
    """Step bound of the quadratic water-log drag (eq 7, the log's capsule the partner) [s].

    The relative normal velocity u of one water particle and a log changes by dt b u|u| / m
    per step with 1/m = 1/m_water + n/m_log: the water particle meets the log once (one
    capsule), the log meets up to ``n_water`` water particles at once (:func:`waters_on_log`),
    all pulling its centre one way, or, spread along it, rocking it with the same effective
    mass (I1 ~ m L^2 / 12 against sum of the levers^2 ~ n L^2 / 12); a single contact at an
    end moves that end as a mass m / 4, hence n >= 4. :func:`drag_limit` on that mass, one
    contact.
    """
    m_eff = 1.0 / (1.0 / m_water + max(n_water, 4.0) / m_log)
    return drag_limit(eta_g, rho_w, r_bar, u, m_eff, contacts=1)


OVERLAP_WARNING = 0.2
"""Peak impact overlap, as a fraction of the radius, above which the scene warns [-]."""

RESOLUTION_WARNING = 0.01
"""float32 warning: slowest resolved speed as a fraction of the scene's speed scale [-]."""


def linear_peak_overlap(m, k, v):
    """Peak overlap of an undamped linear-spring impact of mass m at speed v [m]."""
    return v * np.sqrt(m / k)


def overlap_warning(name, q, r):
    """A message when an impact at the scene's speed scale overlaps more than 20 % of r."""
    if q > OVERLAP_WARNING * r:
        return (
            f"{name}: an impact at the scene's speed scale overlaps {q:.3g} m, {q / r:.0%} "
            f"of the radius {r:.3g} m; raise k_n or expect soft contacts"
        )
    return None


def float32_resolution(dt, extent):
    """Slowest speed a float32 position step resolves at the domain's largest coordinate [m/s]."""
    return float(np.finfo(np.float32).eps) * extent / dt


def critical_dt(limits: list[Limit]) -> Limit:
    return min(limits, key=lambda lim: lim.dt)


def energy_blowup(kinetic, budget, factor=10.0):
    """Index of the first frame whose kinetic energy exceeds ``factor`` x the energy budget.

    The budget is the initial kinetic energy plus the potential energy available
    above the lowest point of the domain [J]; an explicit scheme that gains more
    than that is unstable. Returns -1 when healthy.
    """
    bad = np.nonzero(np.asarray(kinetic) > factor * budget)[0]
    return int(bad[0]) if len(bad) else -1
