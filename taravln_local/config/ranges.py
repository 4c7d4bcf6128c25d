"""The numbers a user types, read strictly: finite, of bounded size, within a documented range.

Every number that reaches a run from a flag, a config or experiment file, ``--gen_kwargs`` or ``--model_args``
is read through :func:`read_number` before anything is written, so a value no backend can take is one line
naming the key and its range -- never ``Infinity`` in ``run_config.json``, an ``OverflowError`` inside an
engine, a 128 TB cache reservation or a seed torch cannot unpack. Two kinds of refusal:

* not a number of the wanted kind (``many``, ``²``, ``1.5`` for an integer, ``true``): ``must be an integer;
  got 'many'``;
* a number, but not one in range: NaN and the infinities however spelled (``nan``, ``inf``, ``1e999``, TOML
  ``inf``, JSON ``Infinity``), an integer of more than :data:`MAX_INT_DIGITS` digits (Python's ``int`` raises
  ``ValueError`` past 4,300, and no range here needs more than 19), or a value outside its :class:`Span`:
  ``must be an integer in [0, 9223372036854775807]; got 18446744073709551616``.

    read_number(" 0.7", Span(0, 2))          # 0.7
    read_number("1e999", Span(0, 2))         # NumberError: must be in [0, 2]; got '1e999'
    read_number("²", SEED)                   # NumberError: must be an integer; got '²'
    SEED.text()                              # 'an integer in [0, 9223372036854775807]'
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Mapping

from taravln_local.errors import BackendError

#: the most digits an integer may have (2**63 - 1 has 19); a longer one is refused before ``int()`` reads it
MAX_INT_DIGITS = 40
#: seeds: torch's generators take 64 bits unsigned, vLLM's server an int64; 2**63 - 1 fits every consumer
MAX_SEED = 2**63 - 1
_INT_TEXT = re.compile(r"[+-]?[0-9][0-9_]*")


class NumberError(ValueError):
    """A value that is not a number of the wanted kind (``kind_error``), or not one within its range.
    ``str()`` is the phrase after the key: ``must be an integer in [1, 32768]; got 0``."""

    def __init__(self, message: str, kind_error: bool):
        super().__init__(message)
        self.kind_error = kind_error


def shown(value: object, limit: int = 40) -> str:
    """``value`` for an error line: its repr, cut to ``limit`` characters (a 5,000-digit number stays one line)."""
    if isinstance(value, int) and not isinstance(value, bool) and abs(value) >= 10**MAX_INT_DIGITS:
        return f"an integer of about {int(value.bit_length() * math.log10(2)) + 1} digits"  # repr() would raise
    text = repr(value)
    return text if len(text) <= limit else f"{text[:limit - 16]}... ({len(text)} chars)"


@dataclass(frozen=True)
class Span:
    """A documented range: ``[low, high]``, or ``(low, high]`` with ``low_open``; ``also``: one value allowed
    outside it (``temperature`` 0, greedy, below its minimum)."""

    low: float
    high: float
    integer: bool = False
    low_open: bool = False
    also: float | None = None

    def holds(self, value: object) -> bool:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            return False
        if isinstance(value, float) and not math.isfinite(value):
            return False
        if self.integer and not isinstance(value, int):
            return False
        if self.also is not None and value == self.also:
            return True
        above = value > self.low if self.low_open else value >= self.low
        return above and value <= self.high

    def text(self) -> str:
        """``an integer in [1, 32768]``, ``0 or in [0.01, 100]``, ``in (0, 1]``."""
        span = f"{'(' if self.low_open else '['}{_num(self.low)}, {_num(self.high)}]"
        what = "an integer in" if self.integer else "in"
        return f"{_num(self.also)} or {what} {span}" if self.also is not None else f"{what} {span}"

    def kind(self) -> str:
        return "an integer" if self.integer else "a number"


def _num(v: float) -> str:
    return str(int(v)) if float(v).is_integer() else repr(float(v))


def read_number(value: object, span: Span) -> int | float:
    """``value`` -- text, or an int / float from a TOML or JSON file -- as a number within ``span`` (an ``int``
    for an integer span, else a ``float``); :class:`NumberError` otherwise (see the module docstring)."""
    out_of_range = NumberError(f"must be {span.text()}; got {shown(value)}", kind_error=False)
    wrong_kind = NumberError(f"must be {span.kind()}; got {shown(value)}", kind_error=True)
    if isinstance(value, bool):
        raise wrong_kind
    number: int | float
    if isinstance(value, str):
        text = value.strip()
        if span.integer:
            if _INT_TEXT.fullmatch(text) and len(text.replace("_", "").lstrip("+-")) > MAX_INT_DIGITS:
                raise out_of_range  # a number, but far beyond any range (and int() refuses it past 4,300 digits)
            try:
                number = int(text)
            except ValueError:
                raise wrong_kind from None
        else:
            try:
                number = float(text)
            except ValueError:
                raise wrong_kind from None
    elif isinstance(value, int):
        if abs(value) >= 10**MAX_INT_DIGITS:
            raise out_of_range
        try:
            number = value if span.integer else float(value)
        except OverflowError:  # an integer too large for a float
            raise out_of_range from None
    elif isinstance(value, float) and not span.integer:
        number = value
    else:
        raise wrong_kind
    if not span.holds(number):
        raise out_of_range
    return number


def read_arg(backend: str, args: Mapping[str, str], key: str, span: Span) -> int | float | None:
    """A backend's ``--model_args`` number, ``args[key]``, within ``span``; None when not given (absent or blank).
    One :class:`BackendError` line names the backend and the key: ``vllm: max_num_seqs='4k' is not an integer``,
    ``openai: timeout must be in [0.001, 86400], got inf``."""
    text = str(args.get(key, "")).strip()
    if not text:
        return None
    try:
        return read_number(text, span)
    except NumberError as exc:
        if exc.kind_error:
            raise BackendError(f"{backend}: {key}={shown(text)} is not {span.kind()}") from None
        got = text if len(text) <= 40 else shown(text)
        raise BackendError(f"{backend}: {key} must be {span.text()}, got {got}") from None


#: a seed: the run's ``--seed``, a role's ``seed=``, a sweep's ``--seeds``, ``random``'s ``seed=``
SEED = Span(0, MAX_SEED, integer=True)
