"""A module's decision in a live session: its outputs, its rule's verdict, what was logged.

Each step's decision reads the module's answers about the bite's item (the
detection that stands for it, picked as offline), the predicted workload, the
item's history from the log (:mod:`biteask.live.history`) and, with memory, the
person's earlier answer. A bite rule that decides in turn (``expected_cost_bite``)
is handed m1's part or m2's (:mod:`biteask.live.bite_turns`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from biteask.backends.base import Answer
from biteask.live.bite_turns import decides_in_turn, first_turn, logged_first_turn, second_turn
from biteask.live.history import item_history, meal_recall
from biteask.live.log import SessionLog
from biteask.live.memory import LiveMemory, bite_question
from biteask.live.operating import decide_steered
from biteask.live.questions import question_id
from biteask.live.session_data import (
    Bite,
    SessionSettings,
    decode_answers,
    majority_token,
    pick_detection,
)
from biteask.outputs import ModuleOutput
from biteask.rules import Decision, ItemHistory, Rule, tags_of
from biteask.spec import M1, M2, Module
from biteask.workload import PastQuery, WorkloadModel


@dataclass(frozen=True)
class ModuleDecisions:
    """A meal's module decisions: what its log, rules, settings, workload model and memory
    say of each step. The session holds one and asks it at every step, telling it the
    meal's clock and questions so far (``now``)."""

    log: SessionLog
    rules: Mapping[str, Rule]
    settings: SessionSettings
    workload: WorkloadModel
    memory: LiveMemory | None

    def decide(
        self,
        number: int,
        timestep: int,
        bite: Bite,
        module: Module,
        answers: Sequence[Answer],
        told: tuple[str | None, str | None],
        chain: tuple[tuple[Module, str], ...],
        now: tuple[int, Sequence[PastQuery]],
    ) -> dict[str, Any]:
        """The rule's decision on this step's outputs (or a remembered answer), and its inputs.

        ``told`` is (what the module is told, the food the bite is believed to be);
        ``now`` the meal's clock and its questions so far (the workload model reads them).
        """
        food = told[1]
        clock, past = now
        rule = self.rules[module.name]
        outputs, picked, plate = self._outputs(number, timestep, bite, module, answers)
        w = self.workload.predict(module.query_type, clock, past)
        recalled = self._recalled(number, timestep, bite, module, told)
        answer: str | None
        quantities: dict[str, float | None]
        if recalled is not None:
            # The person answered this question before: the rule is not consulted.
            queried, quantities, answer = False, {}, recalled
        elif outputs:
            answer = majority_token(outputs) if tags_of(rule).uses_batch else outputs[0].top.token
            tried = (*chain, (module, answer))
            history = item_history(self.log, number, timestep, module, food or answer, tried)
            verdict = self._within_budget(
                self._rule_decision(number, timestep, bite, module, outputs, (w, history))
            )
            queried, quantities = verdict.queried, _json_quantities(verdict.quantities)
            if self.memory is not None and history.food_failures:
                # What the meal taught (--memory): this food failed at an earlier bite.
                queried, quantities["food_failed"] = True, 1.0
        else:
            # The model named nothing the rule could weigh: only the person can say.
            queried, quantities, answer = True, {}, None
        decision = {
            "bite": number,
            "timestep": timestep,
            "clock": clock,
            "module": module.name,
            "rule": rule.name,
            "epsilon": _epsilon(rule, quantities),
            "queried": bool(queried),
            "answer": answer,
            "workload": w,
            "quantities": quantities,
            "picked": picked,
            "plate": plate,
            "confidences": [o.top.confidence for o in outputs],
        }
        if recalled is not None:
            decision["remembered"] = True
        return decision

    def _recalled(
        self,
        number: int,
        timestep: int,
        bite: Bite,
        module: Module,
        told: tuple[str | None, str | None],
    ) -> str | None:
        """With memory, the person's earlier answer to this question (or about this food)."""
        if self.memory is None:
            return None
        upstream, food = told
        return self.memory.recall(bite_question(bite, module, upstream)) or meal_recall(
            self.log, number, timestep, module, food
        )

    def _within_budget(self, decision: Decision) -> Decision:
        """``decision`` within the meal's question budget (``--question-budget``): once the
        rules have asked it, a rule that would ask acts (``budget_spent``)."""
        budget = self.settings.question_budget
        if budget is None or not decision.queried:
            return decision
        asked = sum(1 for e in self.log.events("decision") if e.data["queried"])
        if asked < budget:
            return decision
        spent = {**decision.quantities, "budget_spent": 1.0}
        return replace(decision, queried=False, quantities=spent)

    def _rule_decision(
        self,
        number: int,
        timestep: int,
        bite: Bite,
        module: Module,
        outputs: Sequence[ModuleOutput],
        inputs: tuple[float, ItemHistory],
    ) -> Decision:
        """The rule's decision; a bite rule deciding in turn gets m2's or m1's part too, a
        steered rule the meal, the attempt and its draw (:mod:`biteask.live.operating`)."""
        rule, (w, history) = self.rules[module.name], inputs
        if tags_of(rule).steered:
            return decide_steered(
                rule, outputs, w, history, (number, bite, module.name, self.settings)
            )
        if not decides_in_turn(rule):
            return rule.decide(outputs, w, history)
        if module is M1:
            m2_asked = item_history(self.log, number, timestep, M2).asked
            return first_turn(rule, outputs, w, history, m2_asked)
        base = question_id(number, timestep, M1.name)
        model = self.log.find(f"{base}/model")
        m1_answers = [] if model is None else decode_answers(model.data["answers"])
        m1 = logged_first_turn(
            self.log, number, timestep, self._outputs(number, timestep, bite, M1, m1_answers)[0]
        )
        # m1 named nothing (the person said the food): m2 decides as expected_cost does.
        return (
            rule.decide(outputs, w, history)
            if m1 is None
            else second_turn(rule, m1, outputs, w, history)
        )

    def _outputs(
        self, number: int, timestep: int, bite: Bite, module: Module, answers: Sequence[Answer]
    ) -> tuple[list[ModuleOutput], list[int | None], list[str]]:
        """Per trial, the output about the bite's item; which detection it was; the foods seen."""
        readable = [a for a in answers if a.problem is None]
        if not module.per_item:
            outputs = [a.outputs[0] for a in readable if a.outputs]
            return outputs, [], []
        seen = [d.top.token for a in readable for d in a.outputs]
        plate = list(bite.image.labels) if bite.truth_known else list(dict.fromkeys(seen))
        rng = np.random.default_rng([self.settings.seed, number, timestep])
        picked = [pick_detection(a.outputs, plate, bite.target_label, rng) for a in readable]
        outputs = [a.outputs[i] for a, i in zip(readable, picked, strict=True) if i is not None]
        return outputs, picked, plate


def _epsilon(rule: Rule, quantities: Mapping[str, float | None]) -> float | None:
    """The rule's ε; a steered ε rule's is the ε of the rung it decided at."""
    if tags_of(rule).steered:
        steered: Any = rule
        if steered.steering.ladder.knob == "epsilon":
            return quantities.get("knob_value")
    return rule.epsilon


def _json_quantities(quantities: Mapping[str, float]) -> dict[str, float | None]:
    """The rule's quantities as the log keeps them: one not known live is null.

    A live decision does not know the truth, so a quantity that needs it
    (the conformal rules' ``covered``) is NaN, which JSON cannot hold.
    """
    return {k: v if math.isfinite(v) else None for k, v in quantities.items()}
