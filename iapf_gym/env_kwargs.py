"""Env kwargs given from outside (``iapf-nav ... --env-kwarg KEY=VALUE``), checked once.

The ``evaluate``, ``compare``, ``render``, ``train`` and ``bench env`` commands pass them to
``gym.make`` (and to the native vector env) for every env they make: any suite with any noise
or robot, e.g. ``{"sensor_noise": "realistic"}`` or ``{"kinematics": "diff"}``. The names are
:class:`iapf_gym.env.IAPFNavEnv`'s arguments but those a command sets itself (``scenario``,
``render_mode``) and ``reward_weights`` (not JSON); the values are checked by building one env
with them, so a bad one fails before the first episode with the env's own message.
"""

from __future__ import annotations

import inspect
from collections.abc import Iterable, Mapping
from typing import Any

from iapf_gym.env import IAPFNavEnv

__all__ = ["ENV_KWARG_EXCLUDED", "check_env_kwargs", "env_kwarg_names", "env_kwargs_json"]

#: IAPFNavEnv arguments a command line cannot set: the command sets them, or they are no JSON
ENV_KWARG_EXCLUDED = ("render_mode", "scenario", "reward_weights")


def env_kwarg_names() -> tuple[str, ...]:
    """The env kwargs a command line may set (the arguments of :class:`IAPFNavEnv` but
    :data:`ENV_KWARG_EXCLUDED`)."""
    names = inspect.signature(IAPFNavEnv.__init__).parameters
    return tuple(name for name in names if name != "self" and name not in ENV_KWARG_EXCLUDED)


def check_env_kwargs(pairs: Mapping[str, Any] | Iterable[tuple[str, Any]] | None
                     ) -> dict[str, Any]:
    """The env kwargs as a dict, checked: known names, each given once, values that an env
    accepts (one :class:`IAPFNavEnv` is built with them).

    :raises ValueError: naming the kwarg (``env_kwarg 'sensor_noise': ...``)."""
    items = list(pairs.items()) if isinstance(pairs, Mapping) else list(pairs or ())
    kwargs: dict[str, Any] = {}
    allowed = env_kwarg_names()
    for key, value in items:
        if key not in allowed:
            raise ValueError(f"env_kwarg {key!r}: expected one of {list(allowed)}, got an "
                             f"unknown name")
        if key in kwargs:
            raise ValueError(f"env_kwarg {key!r}: expected each name once, got it twice")
        kwargs[key] = value
    if kwargs:
        try:
            IAPFNavEnv(**kwargs).close()
        except (TypeError, ValueError) as error:
            names = ", ".join(repr(key) for key in kwargs)
            raise ValueError(f"env_kwarg {names}: {error}") from None
    return kwargs


def env_kwargs_json(kwargs: Mapping[str, Any]) -> dict[str, Any]:
    """``kwargs`` as JSON values for the records: a model (``SensorNoise``, ``DriveLimits``)
    as its dict."""
    out: dict[str, Any] = {}
    for key, value in kwargs.items():
        to_dict = getattr(value, "to_dict", None)
        out[key] = to_dict() if callable(to_dict) else value
    return out
