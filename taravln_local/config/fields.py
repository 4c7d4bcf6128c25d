"""How a config field is declared and read: one :class:`Option` per field says its help, its choices, how
its flag parses, its part in a run's identity and the form it is written in.

Every config class (``RunConfig``, ``ScoreConfig``, ``SweepConfig`` ...) is a dataclass whose fields come
from :meth:`Option.field` -- an option shared by several commands is declared once, in
:mod:`taravln_local.config.sections` -- or from :func:`option` for a field only one class has. Everything
else reads those declarations instead of repeating them: the argparse flags (``config.add_arguments``),
the type checks of config-file values (:func:`check_fields`), the config block written into
``results.json`` and hashed (:func:`written_config`), and the hash lists of :mod:`taravln_local.config.identity`
(:func:`identity_roles`).

    batch_size: int = option(8, "episodes stepped together", role=LOCATION)
    guided: bool = option(False, "grammar-constrained answers", role=OUTPUT, form=ON_OFF)

Identity roles (``role=``): OUTPUT decides what an episode's outputs are (hashed); LOCATION says only where,
which episodes or how fast (never hashed); LATER was added once runs existed and is hashed only when not
at its default, so adding an option never makes an existing folder "a different config".

A :class:`Form` is how a value is read and written when that is not the value itself: :data:`ON_OFF` is a
real bool written as the ``"on"``/``"off"`` it was before it became one (so hashes stay), and still read
from those words.
"""

from __future__ import annotations

from dataclasses import Field, dataclass, field, fields, replace
from typing import Any

from taravln_local.errors import UsageError
from taravln_local.config.ranges import Span, shown

OUTPUT = "output"
LOCATION = "location"
LATER = "later"
ROLES = (OUTPUT, LOCATION, LATER)

_OPTION = "option"  # the metadata key of a field's Option


class Form:
    """How a field's value is read (from a flag, a config file, a Python caller) and written into the config
    block, when that is not the value as it is. The base class is the identity; subclasses change a part."""

    def read(self, name: str, value: object, default: object) -> object:
        return value

    def write(self, name: str, value: object) -> dict[str, object]:
        """The config block's keys for this field (usually one: ``{name: value}``)."""
        return {name: value}

    def aliases(self, name: str) -> dict[str, str]:
        """Written keys that are also read as input, each to the part of the value it sets."""
        return {}

    def written_default(self, name: str, default: object) -> dict[str, object]:
        """The keys a block stands for when the field is at its default (:func:`written_defaults`)."""
        return self.write(name, default)

    def merge(self, name: str, base: object, more: object) -> object:
        """``more`` given over ``base`` (a later layer of defaults < file < command line)."""
        return more


_WORDS = {"on": True, "off": False}


class OnOff(Form):
    """A real bool written as ``"on"``/``"off"``, the spelling it had as a string switch."""

    def read(self, name: str, value: object, default: object) -> bool:
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value in _WORDS:
            return _WORDS[value]
        raise UsageError(f'{name} must be true or false (or "on"/"off"); got {shown(value)} ({type(value).__name__})')

    def write(self, name: str, value: object) -> dict[str, object]:
        return {name: "on" if value else "off"}


ON_OFF = OnOff()


class WrittenWhenSet(Form):
    """A field added after runs were written, left out of the config block while at ``default``: the block
    (``results.json``, ``run_config.json``) of every run that does not use it stays exactly as it was, and the
    hash with it; once set, it is written (and hashed) like any field. Reading a block without it gives the
    default, as for any missing key.

        translator_vision: str = option("off", "...", ("off", "first_frame"), role=LATER, form=WrittenWhenSet("off"))
    """

    def __init__(self, default: object) -> None:
        self.default = default

    def write(self, name: str, value: object) -> dict[str, object]:
        return {} if value == self.default else {name: value}

    def written_default(self, name: str, default: object) -> dict[str, object]:
        return {name: default}  # what a block without the key means


@dataclass(frozen=True)
class Option:
    """One config field's declaration. ``takes="list"``: a comma-separated flag, also written as a list in a
    config file; ``takes="table"``: ``k=v,k=v`` options, also written as a table (TOML) or an object (JSON);
    ``takes="paths"``: one or more values after the flag (``--inputs A B``), kept as a list of strings;
    ``span``: a number's documented range (:mod:`taravln_local.config.ranges`), checked with the types."""

    default: Any
    help: str
    choices: tuple[str, ...] | None = None
    takes: str | None = None
    role: str | None = None
    form: Form | None = None
    span: Span | None = None

    def field(self, **changes: Any) -> Any:
        """This option as one class's dataclass field; ``changes`` (``default=False``) hold for that class only."""
        spec = replace(self, **changes) if changes else self
        return field(default=spec.default, metadata={_OPTION: spec})


def option(default: Any, help: str, choices: tuple[str, ...] | None = None, takes: str | None = None,
           role: str | None = None, form: Form | None = None, span: Span | None = None) -> Any:
    """A config field declared where it is used (see :class:`Option`)."""
    return Option(default, help, choices, takes, role, form, span).field()


def spec_of(f: Field) -> Option:
    """The :class:`Option` a config field was declared with."""
    return f.metadata[_OPTION]


# ------------------------------------------------------------------------------------ reading values
def split_list(value: object) -> list[str]:
    """A ``takes="list"`` value as its items: ``"farm, forest"`` or ``["farm", "forest"]``; None is none."""
    if value is None:
        return []
    items = value if isinstance(value, (list, tuple)) else str(value).split(",")
    return [str(v).strip() for v in items if str(v).strip()]


def split_table(name: str, text: str) -> dict[str, str]:
    """``"k=v,k=v"`` as a dict; a bare key, an empty key or a key given twice (``temperature=0.5,temperature=0.9``:
    which one did the user mean?) is one line naming the flag."""
    out: dict[str, str] = {}
    for item in (i.strip() for i in text.split(",")):
        key, eq, value = item.partition("=")
        if item and (not eq or not key.strip()):
            raise UsageError(f"--{name}: {shown(item)} is not key=value")
        if item:
            if key.strip() in out:
                raise UsageError(f"--{name}: {shown(key.strip())} is given twice ({shown(out[key.strip()])} and "
                                 f"{shown(value.strip())}); give each setting once")
            out[key.strip()] = value.strip()
    return out


def check_fields(obj: object, required: tuple[str, ...]) -> None:
    """Shared ``__post_init__`` checks: value types (config files can hold any), required fields set,
    values within their declared choices."""
    for f in fields(obj):
        setattr(obj, f.name, coerce_value(f, getattr(obj, f.name)))
    for name in required:
        if not getattr(obj, name):
            raise UsageError(f"--{name} is required")
    for f in fields(obj):
        choices, span = spec_of(f).choices, spec_of(f).span
        value = getattr(obj, f.name)
        if choices and value is not None and value not in choices:
            raise UsageError(f"--{f.name} must be one of {', '.join(choices)}; got {shown(value)}")
        if span is not None and value is not None and not span.holds(value):
            raise UsageError(f"--{f.name} must be {span.text()}; got {shown(value)}")


_TYPE_WORDS = {"str": "a string", "int": "an integer", "bool": "true or false"}


def coerce_value(f: Field, value: Any) -> Any:
    """``value`` checked against field ``f``'s declared type; lists and tables joined where the flag takes them.

    The command line already gives the right types; a config file can give anything (``batch_size = "abc"``,
    ``principles = 5``), and each wrong type is one line naming the key, not a traceback later.

        scenes = ["farm", "forest"]          -> "farm,forest"
        model_args = {dtype = "bfloat16"}    -> "dtype=bfloat16"
    """
    spec = spec_of(f)
    base = str(f.type).replace(" | None", "").strip()
    if value is None:
        if "None" in str(f.type) or f.default is None:
            return None
        raise UsageError(f"{f.name}: a value is required (got null)")
    if spec.form is not None:
        return spec.form.read(f.name, value, f.default)
    if spec.takes == "paths":
        items = [value] if isinstance(value, str) else value
        if not isinstance(items, (list, tuple)) or not items or not all(isinstance(v, str) and v for v in items):
            raise UsageError(f"{f.name} must be one or more paths; got {shown(value)}")
        return list(items)
    if spec.takes == "list" and isinstance(value, (list, tuple)):
        if not all(isinstance(v, str) and "," not in v for v in value):
            raise UsageError(f"{f.name}: a list must hold strings without commas; got {shown(value)}")
        return ",".join(v.strip() for v in value)
    if spec.takes == "table" and isinstance(value, dict):
        return join_table(f.name, value)
    ok = {"str": isinstance(value, str), "bool": isinstance(value, bool),
          "int": isinstance(value, int) and not isinstance(value, bool)}.get(base, True)
    if not ok:
        also = {"list": " or a list of strings", "table": " or a table of options"}.get(spec.takes or "", "")
        raise UsageError(f"{f.name} must be {_TYPE_WORDS.get(base, base)}{also}; got {shown(value)} "
                         f"({type(value).__name__})")
    return value


def join_table(name: str, table: dict[str, Any]) -> str:
    """A TOML table / JSON object of options as ``k=v,k=v`` (booleans as 1/0)."""
    items = []
    for key, v in table.items():
        if isinstance(v, bool):
            v = "1" if v else "0"
        if not isinstance(v, (str, int, float)) or "," in str(v) or "=" in str(key) or "," in str(key):
            raise UsageError(f"{name}.{key}: option values must be strings or numbers without commas; got {shown(v)}")
        items.append(f"{key}={v}")
    return ",".join(items)


# ------------------------------------------------------------------------- layers of given values
def input_keys(cls: type) -> set[str]:
    """The keys a config file (or a command line) may give for ``cls``: its fields and their forms' aliases."""
    keys = set()
    for f in fields(cls):
        keys.add(f.name)
        form = spec_of(f).form
        keys.update(form.aliases(f.name) if form is not None else ())
    return keys


def alias_clashes(cls: type) -> list[str]:
    """Aliases that are also field names of ``cls`` (one written key would stand for two things)."""
    aliases = {a for f in fields(cls) if spec_of(f).form is not None for a in spec_of(f).form.aliases(f.name)}
    return sorted(aliases & {f.name for f in fields(cls)})


def fold_aliases(cls: type, values: dict[str, Any]) -> dict[str, Any]:
    """``values`` with every alias key (``max_new_tokens``) moved into its field (``gen_kwargs``); an alias
    wins over the same part given in the field within one layer."""
    out = dict(values)
    for f in fields(cls):
        form = spec_of(f).form
        found = {part: out.pop(key) for key, part in (form.aliases(f.name) if form else {}).items() if key in out}
        if form is not None and found:
            out[f.name] = form.merge(f.name, out.get(f.name), found)
    return out


def merge_layers(cls: type, *layers: dict[str, Any]) -> dict[str, Any]:
    """Given values of ``cls``, later layers winning (defaults < file < command line); a field whose form
    merges (generation settings) is merged part by part, everything else replaced whole."""
    forms = {f.name: spec_of(f).form for f in fields(cls)}
    merged: dict[str, Any] = {}
    for layer in layers:
        for key, value in fold_aliases(cls, layer).items():
            form = forms.get(key)
            merged[key] = form.merge(key, merged[key], value) if form is not None and key in merged else value
    return merged


# ------------------------------------------------------------------------------- writing and identity
def written_config(obj: object) -> dict[str, Any]:
    """The config block of ``obj`` as results.json and run_config.json hold it (and the hash reads it):
    each field in declaration order, in its written form."""
    out: dict[str, Any] = {}
    for f in fields(obj):
        form = spec_of(f).form
        value = getattr(obj, f.name)
        out.update(form.write(f.name, value) if form is not None else {f.name: value})
    return out


def identity_roles(cls: type) -> dict[str, str]:
    """Each field's identity role; a field declared without one is a programming error, named here."""
    roles = {f.name: spec_of(f).role for f in fields(cls)}
    missing = sorted(name for name, role in roles.items() if role not in ROLES)
    if missing:
        raise TypeError(f"{cls.__name__}: no identity role (role=OUTPUT, LOCATION or LATER) for {missing}")
    return {name: str(role) for name, role in roles.items()}


def written_defaults(cls: type, role: str) -> dict[str, Any]:
    """The written keys of ``cls``'s fields with ``role``, each with its default's written value."""
    out: dict[str, Any] = {}
    for f in fields(cls):
        spec = spec_of(f)
        if spec.role == role:
            out.update(spec.form.written_default(f.name, f.default) if spec.form is not None else {f.name: f.default})
    return out
