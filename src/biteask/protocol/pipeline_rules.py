"""One rule per module end to end: ``--rule MODULE=NAME`` of ``reproduce`` and ``study``.

The protocol fits every rule of ``--rules`` on every module and tunes its ε
per module; end to end, each rule then runs with every module under that
same rule. ``--rule m1=A --rule m2=B`` adds one more end-to-end row, a
*pipeline*: each module under the rule named for it, at the ε that rule was
given for that module in the ordinary per-module pass (nothing is fitted or
tuned again). The row is named by its parts in pipeline order,
``m1=A+m2=B`` (:func:`pipeline_name`).

Every module of the pipeline must be named: a pipeline row is a comparison
of its own, and a default taken silently for a module left out would be a
row nobody asked for. (The live commands, which drive one meal rather than
compare, do take defaults: ``--rule-m1`` and ``--rule-m2``.)

:func:`parse_module_rules` reads the options (the live commands read theirs
with it too); :func:`check_pipeline_rules` checks them against the protocol's
modules and rules. Every error is a :class:`~biteask.errors.BiteaskInputError`
naming ``--rule``.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence

from biteask.errors import BiteaskInputError
from biteask.rules import Rule, resolve_rule, tags_of
from biteask.spec import Module

#: The option every message names.
OPTION = "--rule"
#: A pipeline's rules: (module name, rule name) per module, in pipeline order.
PipelineRules = tuple[tuple[str, str], ...]


def parse_module_rules(texts: Iterable[str] | None) -> dict[str, str]:
    """``--rule MODULE=NAME`` options: module name → rule name, each module once."""
    rules: dict[str, str] = {}
    for text in texts or ():
        module, equals, rule = (part.strip() for part in text.partition("="))
        if not equals or not module or not rule:
            raise BiteaskInputError(OPTION, f"expected MODULE=NAME (e.g. m3=always), got {text!r}")
        if module in rules:
            raise BiteaskInputError(OPTION, f"module {module!r} is given a rule twice")
        rules[module] = rule
    return rules


def pipeline_name(pairs: PipelineRules) -> str:
    """The row's name: ``m1=A+m2=B`` (modules in pipeline order).

    >>> pipeline_name((("m1", "rule_2"), ("m2", "baseline")))
    'm1=rule_2+m2=baseline'
    """
    return "+".join(f"{module}={rule}" for module, rule in pairs)


def check_pipeline_rules(
    named: Mapping[str, str],
    modules: Sequence[Module],
    rules: Sequence[str],
    classes: Sequence[type[Rule]],
) -> PipelineRules:
    """``named`` (module → rule) checked and put in pipeline order; () when empty.

    Each module must be one of ``modules`` and every module named; each rule
    must be one of ``rules`` (the rules fitted and tuned per module), given
    by its name or anything :func:`~biteask.rules.resolve_rule` reads as it.
    """
    if not named:
        return ()
    names = [m.name for m in modules]
    for module in named:
        if module not in names:
            raise BiteaskInputError(
                OPTION, f"unknown module {module!r}; the pipeline's modules are {', '.join(names)}"
            )
    missing = [m for m in names if m not in named]
    if missing:
        raise BiteaskInputError(
            OPTION,
            f"every module needs a rule: {missing[0]} has none (give --rule {missing[0]}=NAME)",
        )
    pairs = tuple((m, _fitted_rule(m, named[m], rules)) for m in names)
    by_name = dict(zip(rules, classes, strict=True))
    chosen = {rule for _, rule in pairs}
    for rule in sorted(chosen):
        if tags_of(by_name[rule]).plans_bite and len(chosen) > 1:
            raise BiteaskInputError(
                OPTION,
                f"{rule} plans the bite of m1 and m2 together; it cannot share a pipeline "
                "with another rule",
            )
    return pairs


def _fitted_rule(module: str, rule: str, rules: Sequence[str]) -> str:
    """The name under which ``--rules`` fitted ``rule`` (an unknown rule fails here)."""
    if rule in rules:
        return rule
    name = resolve_rule(rule, OPTION).name  # "unknown rule …" for a name no rule has
    if name in rules:
        return name
    raise BiteaskInputError(
        OPTION,
        f"{module}={rule}: {rule!r} is not one of --rules ({', '.join(rules)}); add it there, "
        "so that it is fitted and its ε tuned per module",
    )
