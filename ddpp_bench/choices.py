"""Checking a value against a ``Literal`` of choices: tyro does it for the CLIs; the Python API
(``make_env``, ``make_agent``, the configs) does it here, with an error that names the valid
choices. Also the choices that several layers share."""

from __future__ import annotations

from typing import Literal, get_args

TorchDevice = Literal["auto", "cpu", "cuda"]


def check_choice(value, choices, what: str):
    """``value`` if it is one of the ``Literal`` type ``choices``, else a ValueError naming them."""
    valid = get_args(choices)
    if value not in valid:
        raise ValueError(f"unknown {what} {value!r}; valid: {', '.join(map(str, valid))}")
    return value
