"""What ``vprsearch optimizers [-v]`` prints: every installed optimizer with its one-line doc.

A family (``nlopt:<algorithm>``, ``optuna:<algorithm>``) is one class with many names;
its options are listed once, under the family, except an option that applies to some
of its algorithms only (the class's ``option_variants``: option -> the variants it
applies to), which is listed under those. Without ``-v``: one line per name, as
``--optimizer`` accepts them.
"""

from __future__ import annotations

from typing import Any

from .base import available_optimizers

__all__ = ["optimizer_lines"]

_NAME = 22  # the name column
_OPTION = " " * 24  # the indent of an option line


def _doc(cls: Any, variant: str) -> str:
    return getattr(cls, "variant_descriptions", {}).get(variant, cls.description)


def _option_line(cls: Any, opt: str, indent: str = _OPTION) -> str:
    return f"{indent}{opt}={cls.option_defaults[opt]!r}  {cls.option_docs.get(opt, '')}"


def _variants_of(cls: Any, opt: str) -> tuple[str, ...] | None:
    """The variants an option applies to (None: every one)."""
    only = getattr(cls, "option_variants", {}).get(opt)
    return None if only is None else ((only,) if isinstance(only, str) else tuple(only))


def _family_lines(family: str, cls: Any, names: list[str]) -> list[str]:
    """A family: its line, each algorithm with the options that are its alone, then the shared ones."""
    options = [o for o in cls.option_defaults if o != "algorithm"]
    lines = [f"{family + ':<algorithm>':{_NAME}s} {cls.description}"]
    for name in names:
        variant = name.partition(":")[2]
        lines.append(f"  {name:{_NAME - 2}s} {_doc(cls, variant)}")
        own = [o for o in options if variant in (_variants_of(cls, o) or ())]
        lines += [_option_line(cls, o, _OPTION + "  ") for o in own]
    shared = [o for o in options if _variants_of(cls, o) is None]
    if shared:
        lines.append(f"{_OPTION}options of every {family} algorithm:")
        lines += [_option_line(cls, o) for o in shared]
    return lines


def optimizer_lines(verbose: bool = False) -> list[str]:
    """The listing, one string per line (module doc)."""
    found = available_optimizers()
    if not verbose:
        return [f"{name:{_NAME}s} {_doc(cls, name.partition(':')[2])}" for name, cls in found.items()]
    families: dict[str, list[str]] = {}
    for name, cls in found.items():
        variants: tuple[str, ...] = tuple(getattr(cls, "variants", ()))
        if ":" in name and variants:
            families.setdefault(name.partition(":")[0], []).append(name)
    lines: list[str] = []
    for name, cls in found.items():
        fam = name.partition(":")[0]
        if fam in families:
            if families[fam][0] == name:  # the family once, where its first name falls
                lines += _family_lines(fam, cls, families[fam])
            continue
        lines.append(f"{name:{_NAME}s} {cls.description}")
        lines += [_option_line(cls, o) for o in cls.option_defaults if o != "algorithm"]
    return lines
