"""A command's environment variables in its ``--help``, from its settings class, so the
list, the names and the defaults cannot drift from what the process reads."""

from __future__ import annotations

import argparse
import enum
import textwrap
from pathlib import Path
from typing import Any

from pydantic import AliasChoices
from pydantic_settings import BaseSettings


def env_names(settings: type[BaseSettings], field: str) -> list[str]:
    """The environment variables a field is read from, the first the one to name."""
    info = settings.model_fields[field]
    alias = info.validation_alias
    if isinstance(alias, AliasChoices):
        return [str(choice) for choice in alias.choices]
    if isinstance(alias, str):
        return [alias]
    return [f"{settings.model_config.get('env_prefix', '')}{field}".upper()]


def default_of(settings: type[BaseSettings], field: str) -> Any:
    info = settings.model_fields[field]
    return info.default_factory() if info.default_factory is not None else info.default  # type: ignore[call-arg]


def shown(value: Any) -> str:
    """A default as the environment spells it."""
    if value is None:
        return "none"
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, enum.Enum):
        return str(value.value)
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, list | tuple):
        return ",".join(shown(v) for v in value)
    if value == "":
        return "empty"
    return str(value)


def environment_epilog(settings: type[BaseSettings], width: int = 79) -> str:
    """Every setting's environment variable, its default and, when the field has one,
    its description: the epilog of a command's --help (keep its lines with
    :class:`EpilogFormatter`). An option given on the command line wins."""
    lines = ["environment (an option given on the command line wins):"]
    for field, info in settings.model_fields.items():
        first, *others = env_names(settings, field)
        also = f" (or {', '.join(others)})" if others else ""
        lines.append(f"  {first}{also}, default {shown(default_of(settings, field))}")
        if info.description:
            lines += textwrap.wrap(
                info.description, width, initial_indent=" " * 6, subsequent_indent=" " * 6
            )
    return "\n".join(lines)


class EpilogFormatter(argparse.HelpFormatter):
    """argparse's own layout, but a text of several lines (the epilog) keeps them."""

    def _fill_text(self, text: str, width: int, indent: str) -> str:
        if "\n" in text:
            return "".join(indent + line for line in text.splitlines(keepends=True))
        return super()._fill_text(text, width, indent)
