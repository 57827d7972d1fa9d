"""SAC-PP (the paper's section III-C): SAC + prioritized experience replay + a Performer actor.

Only the defaults differ from SAC: ``replay=auto`` resolves to prioritized and ``model.actor=auto``
to the Performer. Switching either back (``replay=uniform`` or ``model.actor=mlp``) gives the
ablations SAC+Performer and SAC+PER.
"""

from __future__ import annotations

from dataclasses import dataclass

from uavbls.algos.sac import Sac, SacConfig


@dataclass
class SacPPConfig(SacConfig):
    """SAC-PP uses SAC's hyperparameters (the paper gives none of its own)."""


class SacPP(Sac):
    name = "sac_pp"
    config_class = SacPPConfig
    default_actor = "performer"
    default_replay = "prioritized"
