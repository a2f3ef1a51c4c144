"""Result codes of the solvers as enumerations (compare with the members, or with their
string/integer values: ``run.status == RunStatus.STEADY == "steady"``)."""

import enum


class RunStatus(enum.StrEnum):
    """How a run (a collapse, a continuation in G, a BDF integration) ended."""

    COMPLETED = "completed"  # reached t_end, or every requested G
    STEADY = "steady"  # largest speed below the steady threshold after the thread moved
    BREAKUP = "breakup"  # h_min fell below h_break
    SINGULAR_MAP = "singular-map"  # method II: the mapping can no longer represent the shape
    INTERRUPTED = "interrupted"  # SIGINT/SIGTERM: stopped after a step, everything saved
    EVENT = "event"  # a user event of the BDF integrator fired (``Run.event`` says which)
    FAILED = "failed"  # Newton failed at the smallest step, or a state stopped being finite


class NewtonResult(enum.IntEnum):
    """The result code of one Newton solve (an integer inside jit)."""

    SUCCESSFUL = 0
    MAX_STEPS = 1
    DIVERGED = 2
    LINESEARCH = 3

    @property
    def message(self) -> str:
        return {0: "successful", 1: "maximum number of Newton iterations reached",
                2: "non-finite residual or step (diverged)",
                3: "line search failed to reduce |F|"}[int(self)]
