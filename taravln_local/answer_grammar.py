"""The answer format of each stage as a grammar, written once and rendered for every engine.

Small local models fail the answer *format* far more often than the task. With ``--guided on`` every
answer is generated under the grammar of its stage, so it parses by construction:

- ``translate``: an optional ``<thought>`` then ``<after_instruction>``, both bounded plain text;
- ``stl``: an optional ``<thought>`` then ``<subtask_list>`` holding a JSON list of 1..6 objects with
  exactly the fields the subtask-list prompt asks for, steps numbered from 1, the first start condition
  ``"always"`` -- laid out as the prompt's own example;
- ``decide``: an optional ``<thought>``, exactly one ``<action>`` of the four, and a ``<state>`` line that
  keeps a state or makes one of the two allowed changes (pending -> doing, doing -> done);
- ``repair`` and ``check`` (``--method imac``): ``<mistake>`` holding ``None.`` then ``<decision_summary>``, or
  a bounded mistake, ``<corrected_instruction>`` and ``<decision_summary>`` -- the two answers the prompt asks for.

One tree of :class:`Lit` / :class:`Text` / :class:`Seq` / :class:`Alt` / :class:`Opt` nodes per stage is
rendered as EBNF (xgrammar in-process; llama.cpp's GBNF is the same syntax), as a regex (vLLM, SGLang),
and -- for OpenAI's ``response_format``, which only takes JSON -- as a JSON schema whose answer
:meth:`AnswerFormat.from_json` writes back in the tagged form. Free text is bounded in characters so an
answer fits its token budget instead of being cut before its closing tag. The parsers and the protocol
do not change: guidance decides what a model may say, never how it is scored.

    fmt = ANSWER_FORMATS["decide"]
    fmt.ebnf()      # 'root ::= ("<thought>" text120 "</thought>\\n")? "<action>" ...'
    fmt.regex()     # '(<thought>[^<>]{1,120}</thought>\\n)?<action>(\\[FORWARD\\]|...'
    fmt.from_json({"thought": "t", "action": "[STOP]", "state": "Subtask NO.2 changes from doing to done"})
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Any, Callable, Union

from taravln_local.actions import ACTIONS, CHANGES, STATES
from taravln_local.stages import CHECK, DECIDE, REPAIR, STL, TRANSLATE

# --- bounds: characters of free text (about 4 characters a token for English BPE) ------------------------
THOUGHT_CHARS = 200
AFTER_CHARS = 400
DECIDE_THOUGHT_CHARS = 120
STL_MAX_STEPS = 6
STL_FIELD_CHARS = 80
MISTAKE_CHARS = 80
SUMMARY_CHARS = 160


# --- the grammar tree ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class Lit:
    text: str


@dataclass(frozen=True)
class Text:
    """1..``max_chars`` characters of free text: no ``<`` or ``>`` (they would open a tag); inside a JSON
    string (``json=True``) also no quote, backslash or control character, so the list always decodes."""

    max_chars: int
    json: bool = False


@dataclass(frozen=True)
class Seq:
    parts: tuple


@dataclass(frozen=True)
class Alt:
    options: tuple


@dataclass(frozen=True)
class Opt:
    part: Any


Node = Union[Lit, Text, Seq, Alt, Opt]

_TEXT_CLASS = "[^<>]"
_JSON_CLASS = '[^"\\\\<>\\x00-\\x1F\\x7F]'  # the same characters in EBNF and in regex syntax


def _ebnf_lit(text: str) -> str:
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n") + '"'


_REGEX_SPECIAL = set(".^$*+?()[]{}|\\")


def _regex_lit(text: str) -> str:
    return "".join("\\n" if c == "\n" else ("\\" + c if c in _REGEX_SPECIAL else c) for c in text)


def _ebnf(node: Node, rules: dict[str, str]) -> str:
    if isinstance(node, Lit):
        return _ebnf_lit(node.text)
    if isinstance(node, Text):
        name = f"{'jtext' if node.json else 'text'}{node.max_chars}"
        rules[name] = f"{_JSON_CLASS if node.json else _TEXT_CLASS}{{1,{node.max_chars}}}"
        return name
    if isinstance(node, Seq):
        return " ".join(_ebnf(p, rules) for p in node.parts)
    if isinstance(node, Alt):
        return "(" + " | ".join(_ebnf(o, rules) for o in node.options) + ")"
    return "(" + _ebnf(node.part, rules) + ")?"


def _regex(node: Node) -> str:
    if isinstance(node, Lit):
        return _regex_lit(node.text)
    if isinstance(node, Text):
        return f"{_JSON_CLASS if node.json else _TEXT_CLASS}{{1,{node.max_chars}}}"
    if isinstance(node, Seq):
        return "".join(_regex(p) for p in node.parts)
    if isinstance(node, Alt):
        return "(" + "|".join(_regex(o) for o in node.options) + ")"
    return "(" + _regex(node.part) + ")?"


def longest_chars(node: Node) -> int:
    """The most characters an answer under ``node`` can hold (every bounded text at its cap, the longest
    alternative, every optional part taken): what a stage's token budget must leave room for."""
    if isinstance(node, Lit):
        return len(node.text)
    if isinstance(node, Text):
        return node.max_chars
    if isinstance(node, Seq):
        return sum(longest_chars(p) for p in node.parts)
    if isinstance(node, Alt):
        return max(longest_chars(o) for o in node.options)
    return longest_chars(node.part)


# --- one format per stage ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class AnswerFormat:
    stage: str
    grammar: Node
    schema_json: str  # JSON schema of the same answer as an object (for engines that only take JSON)
    render: Callable[[dict[str, Any]], str] = field(compare=False, repr=False)

    def ebnf(self) -> str:
        """xgrammar / GBNF: ``root`` first, then one rule per bounded text kind."""
        rules: dict[str, str] = {}
        root = _ebnf(self.grammar, rules)
        return "\n".join([f"root ::= {root}"] + [f"{name} ::= {body}" for name, body in sorted(rules.items())])

    def regex(self) -> str:
        return _regex(self.grammar)

    def json_schema(self) -> dict[str, Any]:
        return json.loads(self.schema_json)

    def from_json(self, answer: dict[str, Any]) -> str:
        """An answer given as the schema's object, written as the tagged text the parsers read."""
        return self.render(answer)


def _thought(max_chars: int) -> Opt:
    return Opt(Seq((Lit("<thought>"), Text(max_chars), Lit("</thought>\n"))))


def _schema(properties: dict[str, Any], required: list[str]) -> str:
    return json.dumps({"type": "object", "properties": properties, "required": required,
                       "additionalProperties": False}, sort_keys=True)


def _tagged(thought: Any, *parts: tuple[str, str]) -> str:
    head = f"<thought>{thought}</thought>\n" if thought else ""
    return head + "\n".join(f"<{tag}>{value}</{tag}>" for tag, value in parts)


def translate_format() -> AnswerFormat:
    grammar = Seq((_thought(THOUGHT_CHARS), Lit("<after_instruction>"), Text(AFTER_CHARS),
                   Lit("</after_instruction>")))
    schema = _schema({"thought": {"type": "string"}, "after_instruction": {"type": "string"}},
                     ["thought", "after_instruction"])
    return AnswerFormat(TRANSLATE, grammar, schema,
                        lambda a: _tagged(a.get("thought"), ("after_instruction", a.get("after_instruction", ""))))


STL_FIELDS = ("step", "subtask", "start_condition", "end_condition")


def _stl_item(step: int) -> Seq:
    string = Seq((Lit('"'), Text(STL_FIELD_CHARS, json=True), Lit('"')))
    start = Lit('"always"') if step == 1 else string
    return Seq((Lit(f'  {{"step": {step}, "subtask": '), string, Lit(', "start_condition": '), start,
                Lit(', "end_condition": '), string, Lit("}")))


def _render_stl(answer: dict[str, Any]) -> str:
    items = answer.get("subtask_list") or []
    body = ",\n".join("  " + json.dumps({k: item.get(k) for k in STL_FIELDS}, ensure_ascii=False) for item in items)
    return _tagged(answer.get("thought"), ("subtask_list", f"\n[\n{body}\n]\n"))


def stl_format() -> AnswerFormat:
    # steps 1..N as nested optionals: each further step may follow the one before it
    items: Node = _stl_item(STL_MAX_STEPS)
    for step in range(STL_MAX_STEPS - 1, 0, -1):
        items = Seq((_stl_item(step), Opt(Seq((Lit(",\n"), items)))))
    grammar = Seq((_thought(THOUGHT_CHARS), Lit("<subtask_list>\n[\n"), items, Lit("\n]\n</subtask_list>")))
    item = {"type": "object", "additionalProperties": False, "required": list(STL_FIELDS),
            "properties": {"step": {"type": "integer"}, **{k: {"type": "string"} for k in STL_FIELDS[1:]}}}
    schema = _schema({"thought": {"type": "string"},
                      "subtask_list": {"type": "array", "items": item, "minItems": 1, "maxItems": STL_MAX_STEPS}},
                     ["thought", "subtask_list"])
    return AnswerFormat(STL, grammar, schema, _render_stl)


def state_grammar() -> Alt:
    number = Alt(tuple(Lit(str(n)) for n in range(1, STL_MAX_STEPS + 1)))
    keeps = Seq((Lit(" keeps state of "), Alt(tuple(Lit(s) for s in STATES))))
    changes = Alt(tuple(Lit(f" changes from {a} to {b}") for a, b in CHANGES))
    return Alt((Seq((Lit("Subtask NO."), number, Alt((keeps, changes)))),))


def decide_format() -> AnswerFormat:
    grammar = Seq((_thought(DECIDE_THOUGHT_CHARS), Lit("<action>"), Alt(tuple(Lit(a) for a in ACTIONS)),
                   Lit("</action>\n<state>"), state_grammar(), Lit("</state>")))
    schema = _schema({"thought": {"type": "string"}, "action": {"type": "string", "enum": list(ACTIONS)},
                      "state": {"type": "string", "pattern": "^" + _regex(state_grammar()) + "$"}},
                     ["thought", "action", "state"])
    return AnswerFormat(DECIDE, grammar, schema,
                        lambda a: _tagged(a.get("thought"), ("action", a.get("action", "")), ("state", a.get("state", ""))))


def _render_verdict(a: dict[str, Any]) -> str:
    mistake = a.get("mistake") or "None."
    parts = [("mistake", mistake)]
    if mistake != "None.":
        parts.append(("corrected_instruction", a.get("corrected_instruction", "")))
    return _tagged(None, *parts, ("decision_summary", a.get("decision_summary", "")))


def verdict_format(stage: str) -> AnswerFormat:
    """IMAC's repair or check answer: no mistake, or the mistake with the whole corrected text."""
    summary = Seq((Lit("<decision_summary>"), Text(SUMMARY_CHARS), Lit("</decision_summary>")))
    none = Seq((Lit("None.</mistake>\n"), summary))
    found = Seq((Text(MISTAKE_CHARS), Lit("</mistake>\n<corrected_instruction>"), Text(AFTER_CHARS),
                 Lit("</corrected_instruction>\n"), summary))
    grammar = Seq((Lit("<mistake>"), Alt((none, found))))
    schema = _schema({"mistake": {"type": "string"}, "corrected_instruction": {"type": "string"},
                      "decision_summary": {"type": "string"}}, ["mistake", "corrected_instruction", "decision_summary"])
    return AnswerFormat(stage, grammar, schema, _render_verdict)


ANSWER_FORMATS: dict[str, AnswerFormat] = {f.stage: f for f in (translate_format(), stl_format(), decide_format(),
                                                                 verdict_format(REPAIR), verdict_format(CHECK))}
