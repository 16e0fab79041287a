"""The race of the ranking: which grasps get more trials, how many, and when it stops. Pure.

The grasps to rank start with ``--trials`` trials each. After every round the grasps are
scored (``ranking.score_trials``) and ordered (``ranking.ORDER_KEY``); the leader is the first.
A grasp whose 95 % interval lies wholly below the leader's (its upper bound under the leader's
lower bound) is dropped: with 95 % confidence it is worse. The survivors get more trials, all
the same ones (trial ``k`` draws the same errors for every grasp), until

* the leader's lower bound reaches the robust level (``--robust-p-lower``): a robust grasp;
* no survivor's upper bound reaches it: none can be robust at 95 % confidence;
* the survivors have ``--max-trials`` trials each; or
* the trial budget (``--trial-budget`` lifts in all, the first round's included) is spent.

A round brings the survivors to the number of trials at which the leader, succeeding in every
further trial, would be robust (35 for 0.9 after a clean first round), and at least doubles
their trials, so that a leader with failures needs few rounds. Where the budget cannot give
every survivor the round's trials, the best-ordered survivors that it can get them (at least
the leader, with what is left). Each round is one validation of all its worlds.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from wiregrasp_batch.physics.ranking import wilson_interval

ROBUST = "robust"
UNREACHABLE = "unreachable"
MAX_TRIALS = "max_trials"
BUDGET = "budget"
FIXED = "fixed"
NOTHING = "nothing"
OUTCOMES = (ROBUST, UNREACHABLE, MAX_TRIALS, BUDGET, FIXED, NOTHING)
"""How a race ended: a robust leader; no survivor can reach the robust level; the survivors
have ``--max-trials``; the budget is spent; one round only (``--fixed-trials``); no grasp to
rank."""


@dataclass(frozen=True)
class Round:
    """The next round of a race: ``rows`` (indices of the raced grasps) get trials
    ``first .. first + count - 1``."""

    rows: np.ndarray
    first: int
    count: int


def trials_to_reach(successes: int, trials: int, p_target: float, most: int) -> int | None:
    """Fewest trials ``n > trials`` at which ``successes + (n - trials)`` successes of ``n``
    have a 95 % Wilson lower bound of at least ``p_target`` (every further trial succeeding);
    None if no ``n <= most`` does."""
    n = np.arange(trials + 1, most + 1)
    if not len(n):
        return None
    lo, _ = wilson_interval(successes + n - trials, n)
    hit = np.flatnonzero(lo >= p_target)
    return int(n[hit[0]]) if len(hit) else None


def first_round(n_grasps: int, trials: int, budget: int) -> Round:
    """The first round: the first grasps (best nominal margin first) that the budget gives
    ``trials`` trials each."""
    n = min(n_grasps, budget // trials) if trials else 0
    return Round(rows=np.arange(max(n, 0)), first=0, count=trials)


def survivors(scores, alive) -> np.ndarray:
    """Of the rows ``alive`` (indices into ``scores``), those whose upper bound reaches the
    leader's lower bound, in the ranking's order. The leader is the best-ordered alive row."""
    alive = np.asarray(alive, np.int64)
    pos = np.empty(len(scores.order), np.int64)
    pos[scores.order] = np.arange(len(scores.order))
    alive = alive[np.argsort(pos[alive], kind="stable")]
    if not len(alive):
        return alive
    lead = scores.p_lower[alive[0]]
    return alive[scores.p_upper[alive] >= lead]


def next_round(scores, alive, trials_done: int, used: int, tp) -> tuple:
    """The race's next round, or why it ends.

    Parameters
    ----------
    scores : ranking.GraspScores
        Every raced grasp's scores so far.
    alive : (a,) int
        The rows that ran the last round (each has ``trials_done`` trials).
    trials_done : int
        Trials each of them has.
    used : int
        Trial lifts run so far.
    tp : params.TrialParams
        ``robust_p_lower``, ``max_trials``, ``trial_budget``, ``race``.

    Returns
    -------
    (Round or None, outcome or None, survivors (s,) int)
        The round to run and None, or None and the outcome (:data:`OUTCOMES`); the survivors
        in the ranking's order either way.
    """
    surv = survivors(scores, alive)
    if not len(surv):
        return None, NOTHING, surv
    if scores.p_lower[surv[0]] >= tp.robust_p_lower:
        return None, ROBUST, surv
    if not tp.race:
        return None, FIXED, surv
    if not np.any(scores.p_upper[surv] >= tp.robust_p_lower):
        return None, UNREACHABLE, surv
    if trials_done >= tp.max_trials:
        return None, MAX_TRIALS, surv
    lead = surv[0]
    reach = trials_to_reach(int(scores.successes[lead]), trials_done, tp.robust_p_lower,
                            tp.max_trials)
    target = min(tp.max_trials, max(2 * trials_done, reach or 0))
    count = target - trials_done
    left = tp.trial_budget - used
    fit = min(len(surv), left // count)
    if fit >= 1:
        return Round(rows=surv[:fit], first=trials_done, count=count), None, surv
    if left > 0:  # the leader alone, with what is left
        return Round(rows=surv[:1], first=trials_done, count=left), None, surv
    return None, BUDGET, surv
