"""The pipelines of the AgriVLN family by name: ``--method tara|agrivln|imac``.

- ``tara`` (T-araVLN, the default): the translator rewrites the instruction, the subtask list is built from
  the translation, the navigator decides every frame;
- ``agrivln`` (AgriVLN): no translator -- the same run as ``--translator off``, which stays its other spelling;
- ``imac`` (IMAC-AgriVLN): no translator; the VLM checks the instruction against frame 0'0 before the subtask
  list (``repair``) and the current subtask against every decided frame before the decision (``check``),
  rewriting what it finds wrong (docs/evaluator.md §5.4). Its evaluator revision is ``imac`` unless
  ``--protocol_variant`` names another.

The method and the translator switch are one setting written two ways, so :func:`resolve` makes them agree
(``--translator off`` *is* ``agrivln``) and a run's identity hashes the method only where the switch cannot
say it (:func:`implied_by_translator`): every run made before the method existed keeps its config hash.
Unset (None), the switch is the method's own: on for ``tara``, off for the others; set on beside a method
that runs no translator, it contradicts the method and is refused, never quietly dropped.

    >>> resolve("tara", False, None)
    ('agrivln', False, 'tara')
    >>> resolve("imac", None, None)
    ('imac', False, 'imac')
    >>> resolve("imac", None, "agrivln")
    ('imac', False, 'agrivln')
    >>> resolve("imac", True, None)
    Traceback (most recent call last):
    taravln_local.errors.UsageError: --method imac runs no translator, yet --translator on was given; drop --translator (or use --method tara)
"""

from __future__ import annotations

from taravln_local.errors import UsageError

TARA = "tara"
AGRIVLN = "agrivln"
IMAC = "imac"
METHODS = (TARA, AGRIVLN, IMAC)
DEFAULT_VARIANT = "tara"  # --protocol_variant when neither it nor the method names one
_OWN_VARIANT = {IMAC: "imac"}  # a method whose authors scored with their own evaluator revision


def implied_by_translator(translator: bool) -> str:
    """The method the translator switch alone names: ``tara`` with it on, ``agrivln`` with it off."""
    return TARA if translator else AGRIVLN


def resolve(method: str, translator: bool | None, variant: str | None) -> tuple[str, bool, str]:
    """``(method, translator, protocol_variant)`` made consistent: an unset translator is the method's own;
    ``tara`` with it off is ``agrivln``; an unset variant is the method's own (``imac``) or ``tara``. The
    translator set on beside a method that runs none is a :class:`UsageError` (one line)."""
    if method != TARA:
        if translator:
            raise UsageError(f"--method {method} runs no translator, yet --translator on was given; drop "
                             "--translator (or use --method tara)")
        translator = False
    elif translator is None:
        translator = True
    elif not translator:
        method = AGRIVLN
    if variant is None:
        variant = _OWN_VARIANT.get(method, DEFAULT_VARIANT)
    return method, translator, variant


def hashed_method(config: dict) -> bool:
    """Whether a written config's ``method`` says more than its ``translator`` does (only ``imac`` does);
    a config from before the method existed has none."""
    method = config.get("method")
    if method is None:
        return False
    translator = config.get("translator")
    return method != implied_by_translator(translator not in ("off", False))
