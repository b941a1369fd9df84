"""The scene-file schema: one :class:`jdem.schema.Field` table per TOML table (docs/SCENE.md).

Pure data: what keys exist, their types, defaults and ranges. The checks that need more than
one key at a time (regions inside walls, overlaps, dt against the stability limit) live with
the code that builds the scene from them.
"""

from __future__ import annotations

from jdem.schema import REQUIRED, Field
from jdem.terms import TERMS

WALL_NAMES = ("bed", "left", "right", "upstream", "downstream", "top")
PAIRS = tuple(t.name for t in TERMS if t.law == "gravel-contact")
"""The contact tables of ``[contact]``, one ContactParams each (one per contact term): the
gravel's and the logs' ("wood-...")."""

CONTACT = {
    "law": Field("str", "linear", choices=("linear", "hertz")),
    "kn": Field("float", None, positive=True, doc="normal stiffness [N/m]"),
    "kt": Field("float", None, nonnegative=True, doc="tangential stiffness [N/m], default 2/7 kn"),
    "zeta_n": Field("float", 0.2, nonnegative=True),
    "zeta_t": Field("float", None, nonnegative=True),
    "mu": Field("float", 0.5, nonnegative=True),
    "rolling_friction": Field("float", 0.0, nonnegative=True),
    "youngs": Field("float", None, positive=True, doc="Young's modulus [Pa] (hertz)"),
    "poisson": Field("float", 0.25, nonnegative=True),
}
REGION = {"min": Field("vec3", REQUIRED), "max": Field("vec3", REQUIRED)}
DISTRIBUTION = {
    "type": Field("str", REQUIRED, choices=("uniform", "lognormal")),
    "min": Field("float", None, positive=True),
    "max": Field("float", None, positive=True),
    "median": Field("float", None, positive=True),
    "sigma": Field("float", 0.2, positive=True),
}
BLOCK = {
    "kind": Field("str", REQUIRED, choices=("gravel", "water")),
    "diameters": Field("floats", None, positive=True),
    "counts": Field("ints", None, positive=True),
    "diameter": Field("float", None, positive=True),
    "count": Field("int", None, positive=True),
    "distribution": Field("table", None, spec=DISTRIBUTION),
    "density": Field("float", None, positive=True, doc="[kg/m^3]"),
    "region": Field("table", REQUIRED, spec=REGION),
    "packing": Field("str", "cubic", choices=("cubic", "fcc", "random")),
    "spacing": Field("float", 1.0, positive=True),
    "seed": Field("int", 0, nonnegative=True),
    "jitter": Field("float", 0.0, nonnegative=True, doc="random site offset / pitch"),
    "velocity": Field("vec3", [0.0, 0.0, 0.0]),
}
LOGS = {
    "count": Field("int", REQUIRED, positive=True, doc="logs in the block"),
    "diameter": Field("float", REQUIRED, positive=True, doc="[m]"),
    "length": Field("float", REQUIRED, positive=True, doc="end face to end face [m]"),
    "density": Field("float", 700.0, positive=True, doc="wet wood [kg/m^3]"),
    "region": Field("table", REQUIRED, spec=REGION),
    "axis": Field("str", "random", choices=("x", "y", "z", "random")),
    "spacing": Field(
        "float", 0.25, positive=True, maximum=1.0, doc="chain-sphere pitch / diameter [-]"
    ),
    "seed": Field("int", 0, nonnegative=True),
    "velocity": Field("vec3", [0.0, 0.0, 0.0]),
    "water": Field("str", "impermeable", choices=("impermeable", "drag")),
}
PILLARS = {
    "diameter": Field("float", REQUIRED, positive=True),
    "x": Field("float", REQUIRED),
    "y": Field("floats", None),
    "count": Field("int", None, positive=True),
    "gap": Field("float", None, positive=True),
    "height": Field("float", None, positive=True),
    "z0": Field("float", 0.0),
    "water": Field("str", "impermeable", choices=("impermeable", "drag")),
}
DOMAIN = {
    "length": Field("float", REQUIRED, positive=True),
    "width": Field("float", REQUIRED, positive=True),
    "height": Field("float", REQUIRED, positive=True),
    "walls": Field("strs", ["bed", "left", "right", "upstream", "downstream"], choices=WALL_NAMES),
}
WATER_SPEC = {
    "eta_w": Field("float", REQUIRED, nonnegative=True, doc="water damping [N s/m^3]"),
    "eta_g": Field("float", REQUIRED, nonnegative=True, doc="water-gravel drag [-]"),
    "s_E": Field("float", 1.0, positive=True, doc="E_w scale [-]"),
    "rho_w": Field("float", 1000.0, positive=True),
}
NEIGHBOR = {
    "skin": Field("float", None, positive=True, doc="Verlet skin [m], default 0.25 d_min"),
    "capacity_multiplier": Field("float", 1.5, positive=True, maximum=64.0),
    "min_capacity": Field("int", 12, positive=True, doc="smallest candidate-row width"),
    "cell_list": Field("str", "auto", choices=("auto", "on", "off")),
}
OBSERVE = {
    "dam_x": Field("float", None, doc="dam line [m], default: the pillars' x"),
    "deposit_times": Field("floats", [], nonnegative=True),
    "deposit_bin": Field("float", 0.01, positive=True),
    "front_quantile": Field(
        "float", 0.98, positive=True, maximum=1.0, doc="water front: quantile of x"
    ),
}
TOP = {
    "title": Field("str", ""),
    "description": Field("str", ""),
    "precision": Field("str", "float32", choices=("float32", "float64")),
    "dt": Field("number_or_auto", "auto", positive=True),
    "dt_safety": Field("float", 0.1, positive=True, maximum=1.0, doc="fraction of dt_crit"),
    "dt_check": Field("bool", True),
    "duration": Field("float", REQUIRED, positive=True, doc="simulated time [s]"),
    "output_interval": Field("float", None, positive=True),
    "output_stride": Field("int", None, positive=True),
    "chunk_frames": Field("int", 10, positive=True),
    "gravity": Field("float", 9.81, nonnegative=True),
    "slope_deg": Field("float", 0.0),
    "domain": Field("table", REQUIRED, spec=DOMAIN),
    "pillars": Field("tables", [], spec=PILLARS),
    "particles": Field("tables", [], spec=BLOCK),
    "logs": Field("tables", [], spec=LOGS),
    "contact": Field(
        "table",
        {},
        spec={
            **{p: Field("table", None, spec=CONTACT) for p in PAIRS},
            "no_tension": Field("bool", True),
        },
    ),
    "water": Field("table", None, spec=WATER_SPEC),
    "neighbor": Field("table", {}, spec=NEIGHBOR),
    "observe": Field("table", {}, spec=OBSERVE),
}
