"""Config composition: every algorithm × actor composes and validates; mistakes fail early and clearly."""

from __future__ import annotations

import pytest
from hydra.errors import ConfigCompositionException

from uavbls.algos import ALGORITHMS
from uavbls.builders import resolve_choices
from uavbls.config import to_config
from uavbls.validation import ConfigError


@pytest.mark.parametrize("algo", sorted(ALGORITHMS))
@pytest.mark.parametrize("actor", ["auto", "mlp", "performer"])
def test_every_algorithm_and_actor_composes(compose_config, algo, actor):
    config = to_config(compose_config([f"algo={algo}", f"model.actor={actor}"]))
    choices = resolve_choices(config)
    assert config.algo.name == algo
    assert choices.actor == (ALGORITHMS[algo].default_actor if actor == "auto" else actor)


def test_sac_pp_defaults_to_both_additions_and_sac_to_neither(compose_config):
    sac_pp = resolve_choices(to_config(compose_config(["algo=sac_pp"])))
    sac = resolve_choices(to_config(compose_config(["algo=sac"])))
    assert (sac_pp.actor, sac_pp.replay) == ("performer", "prioritized")
    assert (sac.actor, sac.replay) == ("mlp", "uniform")
    ablation = resolve_choices(to_config(compose_config(["algo=sac_pp", "replay=uniform", "model.actor=mlp"])))
    assert (ablation.actor, ablation.replay) == ("mlp", "uniform")


def test_unknown_algorithm_fails_at_composition_naming_the_options(compose_config):
    with pytest.raises(ConfigCompositionException) as error:
        compose_config(["algo=sacpp"])
    assert "algo" in str(error.value) and "sac_pp" in str(error.value)


def test_misspelled_field_fails_at_composition(compose_config):
    with pytest.raises(ConfigCompositionException, match=r"algo\.batchsize"):
        compose_config(["algo.batchsize=512"])


def test_wrong_type_fails_at_composition(compose_config):
    with pytest.raises(ConfigCompositionException, match=r"env\.n_sensors"):
        compose_config(["env.n_sensors=many"])


@pytest.mark.parametrize(
    ("override", "field"),
    [
        ("env.n_sensors=0", "env.n_sensors"),
        ("env.uav.tx_power_min_W=11", "env.uav.tx_power_min_W"),
        ("env.wpt.coverage_m=40", "env.wpt.coverage_m"),
        ("algo.batch_size=0", "algo.batch_size"),
        ("train.total_frames=0", "train.total_frames"),
        ("model.d_model=31", "model.d_model"),
        ("model.set_width=0", "model.set_width"),
        ("replay.alpha=-1", "replay.alpha"),
        ("device=tpu", "device"),
    ],
)
def test_out_of_range_values_fail_with_a_short_message_naming_the_field(compose_config, override, field):
    with pytest.raises(ConfigError) as error:
        to_config(compose_config([override]))
    message = str(error.value)
    assert message.startswith(field + "=")
    assert "\n" not in message and len(message) < 200


def test_prioritized_replay_for_ppo_is_rejected(compose_config):
    with pytest.raises(ConfigError, match=r"replay\.kind"):
        resolve_choices(to_config(compose_config(["algo=ppo", "replay=prioritized"])))


@pytest.mark.parametrize(
    ("override", "field"),
    [("compile.mode=fast", "compile.mode"), ("compile.cpu_simdlen=4", "compile.cpu_simdlen")],
)
def test_invalid_compile_settings_fail_at_composition(compose_config, override, field):
    with pytest.raises(ConfigError, match=field):
        to_config(compose_config([override]))
