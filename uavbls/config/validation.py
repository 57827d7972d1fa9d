"""Config validation helpers shared by every schema: one error type, one way to name a bad field."""

from __future__ import annotations

import dataclasses
import functools
import math
import typing
from collections.abc import Mapping
from enum import StrEnum
from typing import Any


class ConfigError(ValueError):
    """An invalid configuration value; the message names the field, the value and what is allowed."""


class Choice(StrEnum):
    """A closed set of string choices, the type of a config field that takes one of them.

    A field typed with a ``Choice`` is checked by OmegaConf when the config is composed: a value
    that is not one of its members fails there, naming the field and the allowed values. Each
    member's name equals its value, the string YAML and the command line spell (OmegaConf looks
    members up by name), and a member *is* that string: it compares, hashes, formats and dumps
    (YAML, JSON) as the plain string, so ``cfg.env.observation == "paper"`` holds and the resolved
    config, hence every run key of the results store, is unchanged. ``repr`` is the string's too,
    so messages that quote a value read as before.
    """

    def __repr__(self) -> str:
        return repr(self.value)

    @classmethod
    def spelled(cls) -> str:
        """The allowed values as a message spells them: ``'a', 'b' or 'c'``."""
        values = [repr(member.value) for member in cls]
        return values[0] if len(values) == 1 else f"{', '.join(values[:-1])} or {values[-1]}"


@functools.cache
def _choice_fields(schema: type) -> dict[str, type[Choice]]:
    hints = typing.get_type_hints(schema)
    return {
        item.name: hints[item.name]
        for item in dataclasses.fields(schema)
        if isinstance(hints[item.name], type) and issubclass(hints[item.name], Choice)
    }


def convert_choices(config: Any, prefix: str) -> None:
    """Give each :class:`Choice` field of the dataclass ``config`` its member.

    OmegaConf has already converted (and checked) the fields of a composed config; this covers a
    schema built in Python (``EnvConfig(observation="paper")``), whose plain strings it turns into
    members, refusing one that is none with the composed config's allowed values.
    """
    for name, choice in _choice_fields(type(config)).items():
        value = getattr(config, name)
        try:
            object.__setattr__(config, name, choice(value))  # frozen dataclasses too
        except ValueError:
            raise ConfigError(f"{prefix}.{name}={value!r} is invalid: must be {choice.spelled()}") from None


def first_line(error: BaseException) -> str:
    """The first line of an exception's message, or its type when the message is empty."""
    lines = str(error).strip().splitlines()
    return lines[0] if lines else type(error).__name__


def require(condition: bool, field_name: str, value: Any, allowed: str) -> None:
    """Raise :class:`ConfigError` naming ``field_name`` unless ``condition`` holds."""
    if not condition:
        raise ConfigError(f"{field_name}={value!r} is invalid: {allowed}")


def require_positive(prefix: str, **values: float) -> None:
    for name, value in values.items():
        require(value > 0 and math.isfinite(value), f"{prefix}.{name}", value, "must be a finite number > 0")


def require_device(name: str) -> None:
    require(
        name in ("auto", "cpu", "cuda") or (name.startswith("cuda:") and name[5:].isdigit()),
        "device",
        name,
        "must be 'auto', 'cpu', 'cuda' or 'cuda:N'",
    )


# Decibel fields (named *_dB, *_dBm, *_dBi) are converted with 10^(x/10): beyond ±300 dB that
# overflows or underflows a float, and no physical quantity here comes near it.
DECIBEL_SUFFIXES = ("_dB", "_dBm", "_dBi")
DECIBEL_LIMIT = 300.0


def require_finite_numbers(tree: Any, prefix: str = "") -> None:
    """Every float of a config tree (nested mappings and lists, as ``OmegaConf.to_container``
    gives) is finite, and every decibel field lies within ±300 dB: one check for all schemas, run
    before their own range checks, so no field can carry NaN or ±inf into a run."""
    for key, value in tree.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            require_finite_numbers(value, f"{name}.")
            continue
        for number in _flatten([value]):
            if isinstance(number, float):
                require(math.isfinite(number), name, value, "must be a finite number")
                if str(key).endswith(DECIBEL_SUFFIXES):
                    require(abs(number) <= DECIBEL_LIMIT, name, value, f"must lie within ±{DECIBEL_LIMIT:g} dB")


def _flatten(values: Any) -> list[Any]:
    out: list[Any] = []
    for value in values:
        out.extend(_flatten(value) if isinstance(value, (list, tuple)) else [value])
    return out
