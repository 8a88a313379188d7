"""Contact-sequence encoding: CEM-MD members <-> contact schedules (phase lists the TO takes).

A member of the search is ``D`` pairs ``(code, d)``: bit ``i`` of ``code`` set means end-effector ``i``
(in the robot description's order) is in contact, and the phase lasts ``exp(d)`` seconds (paper Eq. 5).
The free phases found by the search are framed by the scenario's fixed leading/trailing phases.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Mapping, Sequence

import numpy as np

from .errors import ErrorCode, PlanningError


@dataclass(frozen=True)
class Phase:
    """End-effectors in contact (in robot order) for ``duration`` seconds.

    ``surfaces`` optionally pins the surface an end-effector touches (fixed phases of a scenario, e.g.
    "feet on the walls"); otherwise the TO chooses it (see ``trajopt.assign_surfaces``). ``fixed`` marks a
    scenario's framing phases, which are discretised with the fixed step instead of a node count.
    ``max_step`` (s, fixed phases): the coarsest step its intervals may have, where a violent motion (a
    jump's flight) needs a finer grid than the rest (``trajopt.intervals_for``); None: no bound of its own.
    """
    contacts: tuple[str, ...]
    duration: float
    surfaces: Mapping[str, str] = field(default_factory=dict)
    fixed: bool = False
    max_step: float | None = None

    def as_dict(self) -> dict:
        out: dict = {"end_effectors": list(self.contacts), "duration": self.duration}
        if self.surfaces:
            out["surfaces"] = dict(self.surfaces)
        if self.max_step is not None:
            out["max_step"] = self.max_step
        return out


ContactSchedule = tuple[Phase, ...]


def code_to_contacts(code: int, ee_names: Sequence[str]) -> tuple[str, ...]:
    if not 0 <= code < 2 ** len(ee_names):
        raise PlanningError(ErrorCode.INVALID_REQUEST,
                            f"contact code {code} out of range 0..{2 ** len(ee_names) - 1}")
    return tuple(name for bit, name in enumerate(ee_names) if code >> bit & 1)


def contact_codes(allowed: Sequence[int], n_end_effectors: int) -> tuple[int, ...]:
    """The codes a free phase may take: ``allowed``, or by default every code but all-in-contact.

    The width follows the robot: ``2 ** n_end_effectors`` codes. A code out of range is an error naming
    the range (a scenario written for another robot)."""
    count = 2 ** n_end_effectors
    if not allowed:
        return tuple(range(count - 1)) if count > 2 else tuple(range(count))
    wrong = [c for c in allowed if not 0 <= c < count]
    if wrong:
        raise PlanningError(ErrorCode.INVALID_REQUEST, f"allowed_codes {wrong} out of range: with {n_end_effectors} "
                            f"end-effectors the contact codes are 0..{count - 1}")
    return tuple(allowed)


def contacts_to_code(contacts: Sequence[str], ee_names: Sequence[str]) -> int:
    code = 0
    for name in contacts:
        if name not in ee_names:
            raise PlanningError(ErrorCode.INVALID_REQUEST,
                                f"unknown end-effector {name!r}; allowed: {list(ee_names)}")
        code |= 1 << ee_names.index(name)
    return code


def duration_from_log(d: float) -> float:
    return float(math.exp(d))


def log_from_duration(seconds: float) -> float:
    if not (math.isfinite(seconds) and seconds > 0):
        raise PlanningError(ErrorCode.INVALID_REQUEST, f"a phase duration must be > 0 s, got {seconds!r}")
    return float(math.log(seconds))


def make_phase(contacts: Sequence[str], duration: float, ee_names: Sequence[str],
               surfaces: Mapping[str, str] | None = None, fixed: bool = False,
               max_step: float | None = None) -> Phase:
    """A validated phase, contacts put in robot order."""
    if not (isinstance(duration, (int, float)) and math.isfinite(duration) and duration > 0):
        raise PlanningError(ErrorCode.INVALID_REQUEST, f"a phase duration must be a finite number > 0 s, "
                            f"got {duration!r}")
    if max_step is not None:
        if not fixed:
            raise PlanningError(ErrorCode.INVALID_REQUEST, "max_step is allowed on a scenario's fixed phases "
                                "only (a searched phase's intervals follow its sampled duration)")
        if isinstance(max_step, bool) or not (isinstance(max_step, (int, float)) and math.isfinite(max_step)
                                              and max_step > 0):
            raise PlanningError(ErrorCode.INVALID_REQUEST, f"a phase's max_step must be a finite number > 0 s "
                                f"(or left out), got {max_step!r}")
        max_step = float(max_step)
    code = contacts_to_code(contacts, ee_names)
    ordered = code_to_contacts(code, ee_names)
    surfaces = dict(surfaces or {})
    stray = [e for e in surfaces if e not in ordered]
    if stray:
        raise PlanningError(ErrorCode.INVALID_REQUEST,
                            f"phase pins surfaces for end-effectors not in contact: {stray}")
    return Phase(ordered, float(duration), surfaces, fixed, max_step)


PHASE_KEYS = ("end_effectors", "duration", "surfaces", "max_step")


def phase_from_dict(spec: Mapping, ee_names: Sequence[str], fixed: bool = False) -> Phase:
    unknown = sorted(set(spec) - set(PHASE_KEYS))
    if unknown:
        raise PlanningError(ErrorCode.INVALID_REQUEST, f"unknown phase keys {unknown}; allowed: {list(PHASE_KEYS)}")
    return make_phase(spec.get("end_effectors", ()), spec.get("duration"), ee_names, spec.get("surfaces"), fixed,
                      spec.get("max_step"))


def decode_member(codes: np.ndarray, log_durations: np.ndarray, ee_names: Sequence[str],
                  leading: Sequence[Phase] = (), trailing: Sequence[Phase] = ()) -> ContactSchedule:
    """The full schedule of one search member: leading fixed phases + free phases + trailing ones."""
    free = tuple(Phase(code_to_contacts(int(c), ee_names), duration_from_log(float(d)))
                 for c, d in zip(codes, log_durations))
    return tuple(leading) + free + tuple(trailing)


def encode_phases(phases: Sequence[Phase], ee_names: Sequence[str]) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of ``decode_member`` for free phases: (codes, log-durations)."""
    codes = np.array([contacts_to_code(p.contacts, ee_names) for p in phases], dtype=int)
    logs = np.array([log_from_duration(p.duration) for p in phases], dtype=float)
    return codes, logs


def schedule_to_dicts(schedule: Sequence[Phase]) -> list[dict]:
    return [p.as_dict() for p in schedule]

