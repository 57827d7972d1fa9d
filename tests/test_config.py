"""Config composition: every algorithm × actor composes and validates; mistakes fail early and clearly."""

from __future__ import annotations

import json

import pytest
from conftest import REPO, run_cli
from hydra.errors import ConfigCompositionException
from omegaconf import OmegaConf

from uavbls.algos import ALGORITHMS
from uavbls.config.schema import CompileMode, ModelConfig, to_config
from uavbls.config.validation import Choice, ConfigError
from uavbls.envs import physics
from uavbls.envs.config import Access, Observation
from uavbls.study.store import run_key
from uavbls.training.builders import load_run_config, resolve_choices


@pytest.mark.parametrize("algo", sorted(ALGORITHMS))
@pytest.mark.parametrize("actor", ["auto", "mlp", "performer"])
def test_every_algorithm_and_actor_composes(compose_config, algo, actor):
    config = to_config(compose_config([f"algo={algo}", f"model.actor={actor}"]))
    if getattr(ALGORITHMS[algo], "multi_agent", False) and actor == "performer":
        # a fleet's Performer reads sensor and UAV tokens, not the stacked frames of the default tokens
        with pytest.raises(ConfigError, match=rf"model\.tokens='temporal' is invalid for algo={algo}"):
            resolve_choices(config)
        config = to_config(compose_config([f"algo={algo}", "model.actor=performer", "model.tokens=sensors"]))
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


def test_invalid_compile_settings_fail_at_composition(compose_config):
    with pytest.raises(ConfigCompositionException) as error:
        compose_config(["compile.mode=fast"])
    assert "compile.mode" in composition_message(error.value)
    with pytest.raises(ConfigError, match=r"compile\.cpu_simdlen"):
        to_config(compose_config(["compile.cpu_simdlen=4"]))


# --------------------------------------------------------------------------- closed string choices
def composition_message(error: BaseException) -> str:
    """What Hydra prints for a composition error: the error and the OmegaConf error it wraps."""
    return f"{error}\n{error.__cause__}"


CHOICE_FIELDS = [
    # (override prefix, field, allowed values in the schema's order)
    ([], "model.actor", ["auto", "performer", "mlp"]),
    ([], "model.activation", ["relu", "tanh", "elu"]),
    ([], "model.critic_norm", ["none", "layer"]),
    ([], "model.critic", ["mlp", "set"]),
    ([], "model.tokens", ["temporal", "sensors"]),
    ([], "model.attention", ["favor", "softmax"]),
    ([], "replay.kind", ["auto", "prioritized", "uniform"]),
    ([], "logger.backend", ["wandb", "tensorboard", "csv", "none"]),
    ([], "logger.mode", ["offline", "online", "disabled"]),
    ([], "compile.mode", ["default", "reduce-overhead", "max-autotune", "max-autotune-no-cudagraphs"]),
    ([], "env.channel.fading", ["expected", "sampled"]),
    ([], "env.channel.access", ["ofdma", "tdma", "noma"]),
    ([], "env.reward.fairness_over", ["energy", "data"]),
    ([], "env.layout", ["fixed", "resample"]),
    ([], "env.observation", ["paper", "rich"]),
    (["algo=sac"], "algo.loss_function", ["l2", "smooth_l1"]),
    (["algo=td3"], "algo.loss_function", ["l2", "smooth_l1"]),
]


@pytest.mark.parametrize(("prefix", "field", "allowed"), CHOICE_FIELDS, ids=[f"{p}{f}" for p, f, _ in CHOICE_FIELDS])
def test_a_value_outside_a_closed_choice_fails_at_composition_naming_field_and_values(
    compose_config, prefix, field, allowed
):
    with pytest.raises(ConfigCompositionException) as error:
        compose_config([*prefix, f"{field}=bogus"])
    message = composition_message(error.value)
    assert f"{field}=bogus" in message and f"full_key: {field}" in message
    assert f"expected one of [{', '.join(allowed)}]" in message
    for value in allowed:  # and every allowed value composes
        to_config(compose_config([*prefix, f"{field}={value}"]))


def test_every_choice_member_is_its_plain_string():
    """OmegaConf looks a member up by its name, and YAML, JSON and the store's keys see its value:
    the two must be the same string, and the member must behave as that string."""
    choices = [Observation, Access, CompileMode, *Choice.__subclasses__()]
    assert len(set(choices)) >= 14
    for choice in choices:
        for member in choice:
            assert member.name == member.value == str(member) == f"{member}" == json.loads(json.dumps(member))
            assert member == member.value and hash(member) == hash(member.value) and repr(member) == repr(member.value)
    assert set(Access) == set(physics.ACCESS_SCHEMES)


def test_the_resolved_config_holds_plain_strings_so_run_keys_and_saved_configs_do_not_change(compose_config):
    cfg = compose_config(["algo=td3", "env.observation=paper", "compile.mode=max-autotune", "model.critic=set"])
    container = OmegaConf.to_container(cfg, resolve=True)
    plain = OmegaConf.to_container(cfg, resolve=True, enum_to_str=True)
    # The store's run key, a JSON dump and the YAML of the run folder's config.yaml: as of plain strings.
    assert run_key(cfg) == run_key(plain)
    assert json.dumps(container, sort_keys=True) == json.dumps(plain, sort_keys=True)
    assert OmegaConf.to_yaml(cfg, resolve=True) == OmegaConf.to_yaml(OmegaConf.create(plain))
    for key, value in [("env.observation", "paper"), ("algo.loss_function", "l2"), ("compile.mode", "max-autotune")]:
        member = OmegaConf.select(cfg, key)
        assert isinstance(member, Choice) and member == value
        assert type(OmegaConf.select(OmegaConf.create(plain), key)) is str
    config = to_config(cfg)
    assert config.env.observation == "paper" and config.env.observation is Observation.paper


def test_a_saved_config_yaml_of_plain_strings_loads_typed_for_resume(compose_config, tmp_path):
    cfg = compose_config(["env.observation=paper", "env.channel.access=noma", "compile.mode=reduce-overhead"])
    (tmp_path / "config.yaml").write_text(OmegaConf.to_yaml(OmegaConf.create(OmegaConf.to_container(cfg))))
    assert "observation: paper\n" in (tmp_path / "config.yaml").read_text()
    config = to_config(load_run_config(tmp_path))
    assert config.env.observation is Observation.paper and config.env.channel.access is Access.noma
    assert config.compile.mode is CompileMode("reduce-overhead")


def test_a_schema_built_in_python_gets_members_and_refuses_other_strings():
    model = ModelConfig(actor="mlp", attention="softmax")
    assert type(model.actor).__name__ == "Actor" and model.actor == "mlp" and model.attention == "softmax"
    with pytest.raises(ConfigError, match=r"^model\.tokens='time' is invalid: must be 'temporal' or 'sensors'$"):
        ModelConfig(tokens="time")


@pytest.mark.slow
def test_a_bad_choice_on_the_command_line_stops_with_a_short_message_naming_field_and_values(tmp_path):
    result = run_cli("uavbls.train", ["logger=none", "env.observation=bogus", f"hydra.run.dir={tmp_path}"], cwd=REPO)
    assert result.returncode != 0
    assert "env.observation=bogus" in result.stderr and "expected one of [paper, rich]" in result.stderr
    assert "Traceback" not in result.stderr and len(result.stderr.splitlines()) < 12
    assert not (tmp_path / "config.yaml").exists()
    result = run_cli("uavbls.evaluate", [f"run_dir={tmp_path}", "env.layout=grid"], cwd=REPO)
    assert result.returncode != 0 and "expected one of [fixed, resample]" in result.stderr
    assert "Traceback" not in result.stderr


@pytest.mark.parametrize(
    "overrides",
    [
        ["seed=3", "algo=sac", "run_name=sac_s3"],  # a per-run value before the groups
        ["algo=ppo", "regime=parallel", "env.n_sensors=40", "seed=7", "run_name=ppo_s7", "seed=8"],  # the last wins
        ["algo=sac_pp", "env.observation=rich"],
    ],
)
def test_the_cached_study_composition_is_hydras_own(overrides):
    from uavbls.conf import CONF_DIR

    from uavbls.config.compose import compose_config, compose_train_config

    hydras = compose_config(CONF_DIR, "config", overrides)  # no cache: Hydra composes every override
    for _ in range(2):  # the second call comes from the cache, and a copy may be changed freely
        cached = compose_train_config(overrides)
        assert OmegaConf.to_container(cached, resolve=True) == OmegaConf.to_container(hydras, resolve=True)
        assert OmegaConf.is_struct(cached) == OmegaConf.is_struct(hydras)
        cached.seed = 123
