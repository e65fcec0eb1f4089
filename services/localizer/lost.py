"""When the localizer has lost the robot: the rule the node and the simulated localizer share.

Two signs, either enough: the particles have spread (the filter knows it does not know), or the
lasers see through the map's walls at the pose, on the mean of the last scans that could tell (it
is sure, and wrong: a robot carried elsewhere). A scan in open space, with too few walls in reach,
tells nothing and is left out. Found again once the spread is within its limit and the see-through
share under a lower one, so that a filter near the limit does not flap; after a reset (a pose
given, a driver started again) it waits for a few scans that can tell, or a window of any.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass


@dataclass(frozen=True)
class LostRule:
    spread: float = 0.5  # m: particles spread over this are a robot lost
    see_through: float = 0.35  # the mean share of readings through the map's walls, over ...
    window: int = 10  # ... this many scans that can tell (1 s at 10 Hz): one scan past a corner is no wrong pose
    found_ratio: float = 0.7  # found again with the mean share under this share of the lost limit
    found_after: int = 3  # scans that can tell, after a reset, before it is found (or `window` scans of any)

    @property
    def found_see_through(self) -> float:
        return self.see_through if self.see_through >= 1 else self.found_ratio * self.see_through  # 1: off

    def __post_init__(self):
        if not self.spread > 0:
            raise ValueError("--lost-spread must be positive")
        if not 0 < self.see_through <= 1:
            raise ValueError("--lost-see-through must lie in (0, 1] (1: never lost on it)")
        if self.window < 1 or not 0 < self.found_ratio <= 1 or not 1 <= self.found_after <= self.window:
            raise ValueError("the lost rule needs window >= 1, found_ratio in (0, 1] and 1 <= found_after <= window")


class LostCheck:
    """Tracking or lost, judged at every scan matched."""

    def __init__(self, rule: LostRule = LostRule()):
        self.rule = rule
        self.shares: deque[float] = deque(maxlen=rule.window)
        self.tracking = False  # nothing is known until the first scans are matched
        self.scans = 0  # judged since the reset
        self.spread = self.see_through = float("nan")

    def reset(self) -> None:
        """The filter started again (an initial pose, a driver started again): the scans before say
        nothing of the new pose."""
        self.shares.clear()
        self.tracking, self.scans = False, 0

    def judge(self, spread: float, see_through: float | None) -> bool:
        """Take one scan's spread and see-through share (None: it cannot tell); True when the state
        changed."""
        if see_through is not None:
            self.shares.append(see_through)
        self.scans += 1
        self.spread = spread
        self.see_through = sum(self.shares) / len(self.shares) if self.shares else 0.0
        r = self.rule
        if self.tracking:
            tracking = self.spread <= r.spread and self.see_through <= r.see_through
        else:
            known = len(self.shares) >= r.found_after or self.scans >= r.window
            tracking = known and self.spread <= r.spread and self.see_through <= r.found_see_through
        changed, self.tracking = tracking != self.tracking, tracking
        return changed

    def reason(self) -> str:
        r = self.rule
        through = f"{100 * self.see_through:.0f}% of the laser's readings go through walls of the map at the pose"
        if self.tracking:
            return f"particles within {self.spread:.2f} m, {through}"
        if self.spread > r.spread:
            return f"the particles spread over {self.spread:.2f} m (over {r.spread:g})"
        if self.see_through > r.found_see_through:
            return f"{through} (lost over {100 * r.see_through:.0f}%, found under " \
                   f"{100 * r.found_see_through:.0f}%): the pose is wrong; if the robot was carried, give its " \
                   "pose on initialpose (snhi pose X Y YAW)"
        return f"matching the scans to the pose ({self.scans} so far)"
