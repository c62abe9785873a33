"""The one bundle the compiled phases of a step take: a core's batch arrays, this step's
outputs and the rules' constants, as a numba structref.

A core (:class:`~explore_viz.env.core.BatchedExplorationEnv` and its subclasses) builds it once,
from the arrays it owns (the bundle holds references to them, not copies: whatever a kernel writes
through the bundle is in the core's arrays, and the core never rebinds them), and hands it to each
phase of :mod:`explore_viz.env.phases`. A structref, not a NamedTuple: numba types a structref
argument by one attribute lookup, where a tuple of 40 fields costs more per call than the 40
positional arguments it replaces (measured: 1.6 µs against 17 µs and 9 µs a call).

The Python side never reads the bundle's fields (the proxy defines no Python accessors): the
core keeps its own references to the same arrays.
"""

from __future__ import annotations

from typing import Any

from numba import njit, types
from numba.experimental import structref

# The core's arrays the phases read and write (names as the core's attributes, see core.py).
STATE_FIELDS = (
    "arena", "maps", "positions", "step_count", "known", "known_free", "prev_discovered", "d_since",
    "d_shared", "links", "failed_links", "link_fails", "reach", "action_masks", "inflight", "inflight_valid",
)
# This step's outputs, rewritten in full by every step (the core copies those it hands out).
STEP_FIELDS = (
    "actions", "old_positions", "collided", "discovered", "discovered_free", "comm_gain", "n_unknown",
    "exchange", "rewards", "terms",
)
# The rules' constants (EnvConfig), each of one numba type whatever Python type the config holds.
RULE_FIELDS = {
    "detection_pad": int, "comm_pad": int, "study_case": int, "e_max": float, "r_rep": float,
    "r_bou": float, "r_col": float, "r_ndi": float, "r_exp": float, "use_action_mask": bool,
    "comm_latency": int, "comm_bandwidth": int,
    "lossy": bool,  # links can fail (comm_loss > 0): the step reads this step's draw, link_fails
    "full_transmission": bool,  # redraw transmission maps whole (moves may jump more than a cell)
}
FIELDS = STATE_FIELDS + STEP_FIELDS + tuple(RULE_FIELDS)


@structref.register
class BatchStateType(types.StructRef):
    def preprocess_fields(self, fields):
        return tuple((name, types.unliteral(typ)) for name, typ in fields)


class BatchState(structref.StructRefProxy):
    """A handle on a core's arrays and rules for the compiled phases (see the module doc)."""


structref.define_constructor(BatchState, BatchStateType, FIELDS)
structref.define_boxing(BatchStateType, BatchState)


@njit(cache=True)
def new_batch_state(*values):
    """The bundle of ``values`` in the order of FIELDS."""
    return BatchState(*values)


def batch_state(arrays: dict[str, Any], rules: dict[str, Any]) -> BatchState:
    """The bundle of ``arrays`` (every name of STATE_FIELDS and STEP_FIELDS) and ``rules`` (every
    name of RULE_FIELDS, cast to its type)."""
    values = [arrays[name] for name in STATE_FIELDS + STEP_FIELDS]
    values += [cast(rules[name]) for name, cast in RULE_FIELDS.items()]
    return new_batch_state(*values)
