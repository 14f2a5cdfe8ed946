"""``usvf run --respawn`` and ``--kill``: a vessel process that dies is started again (realtime).

Like launch's ``respawn=True`` with ``respawn_delay``: a child of a vessel (``usv<i>_guidance``,
``usv<i>_controller`` or ``usv<i>_host``) that ends while the run goes on is restarted with the same
command line after ``delay`` s, at most ``limit`` times per child; the plant is never restarted (it
is the world). The restarted node begins from a fresh law state (spec §16.3, last item) and rejoins
through the neighbours' stale/lost handling (§16.2). Each death and each restart is a RunEvent
(level 1 = WARN of spec §16.2) on ``/usvf/events`` from ``/usvf_run``, so the bag holds them.

``--kill CHILD@T`` sends SIGKILL to a child's process group when the run's sim time reaches T s
(a crash of the onboard computer's process; the realtime counterpart of a ``node_faults`` entry).
"""

from __future__ import annotations

import math
import re
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

import numpy as np

from usv_core.record import RunRecord

from .metrics import formation_error, hold_start, pair_distances

#: A restarted vessel must be back in its slot this long after its restart, s (issue 9; spec §16.4's
#: guidance-stop row: "its error below 0.5 m (held 5 s) within 40 s after t1").
REJOIN_WITHIN_S = 40.0
#: RunEvent level of the death and restart events (WARN, spec §16.2's level for link changes).
LEVEL_WARN = 1
_VESSEL_CHILD = re.compile(r"^usv(\d+)_(guidance|controller|host)$")


@dataclass(frozen=True)
class RespawnPolicy:
    """Restart delay (s) and the most restarts per child."""

    delay_s: float = 1.0
    limit: int = 3


@dataclass(frozen=True)
class KillAt:
    """SIGKILL of child ``name`` when sim time reaches ``t`` s."""

    name: str
    t: float


def parse_kill(text: str) -> KillAt:
    """``usv4_guidance@100`` -> KillAt('usv4_guidance', 100.0); ValueError naming the format."""
    name, sep, t = text.partition("@")
    try:
        tt = float(t)
    except ValueError:
        tt = float("nan")
    if not sep or not _VESSEL_CHILD.match(name) or not tt >= 0.0:
        raise ValueError(f"--kill: expected CHILD@T with CHILD a vessel process (usv<i>_guidance, "
                         f"usv<i>_controller or usv<i>_host) and T >= 0 s of sim time, got {text!r}")
    return KillAt(name, tt)


def vessel_of(child_name: str) -> int | None:
    """The vessel (1-based) of a vessel child, None for the plant or a single host."""
    m = _VESSEL_CHILD.match(child_name)
    return int(m.group(1)) if m else None


@dataclass
class Supervisor:
    """Kills scheduled by sim time, restarts of dead vessel children, and their RunEvents."""

    policy: RespawnPolicy | None
    kills: Sequence[KillAt] = ()
    publish: Callable[[int, int, str], None] = lambda vessel, k, text: None  #: (vessel, k, text)
    restarts: dict[str, int] = field(default_factory=dict)
    log: list[dict[str, Any]] = field(default_factory=list)  #: what happened, for run.json
    _pending: dict[str, float] = field(default_factory=dict)
    _done_kills: set[int] = field(default_factory=set)

    def due_kills(self, t_sim: float) -> list[KillAt]:
        """The kills whose time has come (each once)."""
        out = []
        for q, kill in enumerate(self.kills):
            if q not in self._done_kills and t_sim >= kill.t:
                self._done_kills.add(q)
                out.append(kill)
        return out

    def on_death(self, child: Any, k: int, how: str) -> bool:
        """A child ended while the run goes on: True if it will be restarted (not a failure)."""
        v = vessel_of(child.name)
        if self.policy is None or v is None or child.returncode == 0:  # exit 0: it saw the run's DONE
            return False
        n = self.restarts.get(child.name, 0)
        if n >= self.policy.limit:
            self._event(v, k, f"{child.label} died ({how}); restart limit {self.policy.limit} reached", child.name,
                        "died")
            return False
        self._pending[child.name] = time.monotonic() + self.policy.delay_s
        self._event(v, k, f"{child.label} died ({how}); restart {n + 1} of {self.policy.limit} in "
                          f"{self.policy.delay_s:g} s", child.name, "died")
        return True

    def due_restarts(self) -> list[str]:
        """Names of the children whose restart delay has passed (each once)."""
        now = time.monotonic()
        due = [name for name, t in self._pending.items() if now >= t]
        for name in due:
            del self._pending[name]
            self.restarts[name] = self.restarts.get(name, 0) + 1
        return due

    def restarted(self, child: Any, k: int) -> None:
        v = vessel_of(child.name) or 0
        self._event(v, k, f"{child.label} restarted (restart {self.restarts.get(child.name, 0)}, "
                          f"pid {child.proc.pid if child.proc else None})", child.name, "restarted")

    def pending(self) -> bool:
        return bool(self._pending)

    def _event(self, vessel: int, k: int, text: str, name: str, what: str) -> None:
        self.log.append({"child": name, "vessel": vessel, "k": int(k), "wall": time.time(), "what": what,
                         "text": text})
        self.publish(vessel, int(k), text)


def rejoin_verdict(rec: RunRecord, sc: Any, log: Sequence[dict[str, Any]], *, within_s: float = REJOIN_WITHIN_S
                   ) -> dict[str, Any] | None:
    """Did the fleet take the crash and the restart (issue 9, the guidance-stop row of spec §16.4)?

    * no pair of vessels closer than ``apf.R_lo`` over the recorded run;
    * each restarted vessel back in its slot: its formation error ``||p_i - p_0 - p_id||`` below
      ``metrics.conv_thresh`` for ``metrics.conv_hold`` s, from a time at most ``within_s`` after
      its restart (spec §16.4's "first time after t1 from which the error stays below 0.5 m for 5 s").

    None without a restart. A record that ends before a verdict is possible says so ("judged": False).
    """
    restarts = [e for e in log if e.get("what") == "restarted" and e.get("vessel")]
    if not restarts:
        return None
    t = np.asarray(rec.t, float)
    t_end = float(t[-1]) if len(t) else 0.0
    d, _ = pair_distances(rec)
    min_pair = float(d.min()) if d.size else math.inf
    err = np.linalg.norm(formation_error(rec), axis=2)  # (K+1, N)
    thresh, hold = float(sc.metrics.conv_thresh), float(sc.metrics.conv_hold)
    dt = float(sc.sim.dt_ctrl)
    vessels = []
    for e in restarts:
        v, t_r = int(e["vessel"]), int(e["k"]) * dt
        back = hold_start(t, err[:, v - 1] < thresh, t_r, hold) if len(t) > 1 else None
        judged = back is not None or t_end >= t_r + within_s + hold
        vessels.append({"vessel": v, "child": e.get("child"), "t_restart": round(t_r, 3),
                        "back_in_slot_after_s": None if back is None else round(back - t_r, 3),
                        "judged": judged, "pass": bool(back is not None and back - t_r <= within_s)})
    pairs_ok = min_pair >= float(sc.apf.R_lo)
    return {"min_pair_distance": round(min_pair, 4), "R_lo": float(sc.apf.R_lo), "pairs_pass": pairs_ok,
            "within_s": within_s, "record_ends_s": round(t_end, 3), "vessels": vessels,
            "judged": all(x["judged"] for x in vessels),
            "pass": pairs_ok and all(x["pass"] for x in vessels)}
