"""The 40-particle water column (float64) that the calibration and design tests fit."""


def column_toml(duration: float = 0.03) -> str:
    """The column's scene text, run for ``duration`` [s] with frames every 3 ms."""
    return f"""
precision = "float64"
duration = {duration}
output_interval = 0.003
[domain]
length = 0.12
width = 0.0124
height = 0.06
[[particles]]
kind = "water"
diameter = 0.006
count = 40
region = {{ min = [0.0, 0.0, 0.0], max = [0.025, 0.0124, 0.040] }}
packing = "fcc"
spacing = 1.0205
jitter = 0.005
seed = 1
[water]
eta_w = 300.0
eta_g = 1.0
s_E = 1e-3
[observe]
front_quantile = 0.9
"""


COLUMN = column_toml()
