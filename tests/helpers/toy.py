"""A toy experiment for optimiser and uncertainty tests: its prediction is the residual."""

import dataclasses

import numpy as np


@dataclasses.dataclass
class Identity:
    """An 'experiment' of ``members`` packings whose residuals are the packing mean of the
    member predictions."""

    members: int = 1

    @staticmethod
    def residuals(member_predictions):
        return np.mean(member_predictions, axis=0)
