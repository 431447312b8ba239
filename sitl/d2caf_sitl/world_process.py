"""The MCM world of a squad of processes (``d2caf squad``): sonar, reacquisition sensor, survey tasks.

In the simulator the world reads the vehicles' true state; here every instance is its own process,
so this process reads what the instances know, over their operator interface (JSON-RPC,
:mod:`d2caf.rpc`, loopback with ``allow_unauthenticated_writes``):

- ``instance.status`` of every instance with agents, every ``poll_s`` wall seconds: each vehicle's
  task, phase and reported position and energy. The positions go to the channel broker
  (``positions`` control message) so that ranges follow the vehicles; the track of a survey
  vehicle working a ``survey`` task goes through the survey sonar (every ``sensor_period_s`` of
  mission time) and each new contact becomes a ``reacquire`` task injected on that vehicle's
  instance (``tasks.inject``); a reacquire reported done is classified by the reacquisition
  sensor at the reported position, and a mine-like one becomes ``identify`` on the instance that
  did it.
- At the start, the operator's survey tasks (the area cut into one strip per survey vehicle) are
  injected on the first gateway (the topside if there is none), as ``d2caf sim`` does; with no
  survey vehicle in the scenario none is injected. That moment is mission time 0 (the state's
  ``clock_zero_s``, on the squad's shared clock): the launcher runs the fault plan from it, and
  every mission time here counts from it.
- A ``mission: clearance`` starts with the one clearance instead, injected the same way; its
  survey boxes join the world's table when an instance lists them, a true mine identified
  spawns a ``neutralize``, a neutralize done removes its mine, and the state carries the
  ``task_tree`` (:mod:`d2caf_sitl.clearance_process`, as :mod:`d2caf_sitl.clearance` in the
  simulator).
- ``tasks.list`` of every instance: a task's state is the most advanced any instance knows; when
  every task the world created is done or cancelled the mission is complete (never while a
  task is open, one that died with its instance included).

An instance that does not answer (killed, restarting) never stops the world: a task meant for it
goes to the operator's instance, else to any instance that answers, else it waits and is injected
at a later poll (the mission is not complete meanwhile).

Simplifications (documented in the squad report): positions are the vehicles' reports (the stubs
navigate perfectly), not ground truth; busy and duplicated effort are sampled at ``poll_s``.

Everything it knows is written to ``state_path`` (JSON, replaced atomically every poll, and once
more when it stops, after a last look at every instance's tasks), which the launcher reads for
the report. Run as ``python -m d2caf_sitl.world_process PLAN.json``.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from d2caf.errors import D2cafError
from d2caf.rpc import RpcClient
from d2caf_sitl.broker import broker_control
from d2caf_sitl.clearance import NEUTRALIZE
from d2caf_sitl.clearance_process import TreeWatch, can_neutralize, clearance_params
from d2caf_sitl.kernel import Simulation
from d2caf_sitl.mcm_world import Contact, TrackSegment
from d2caf_sitl.report import most_advanced
from d2caf_sitl.scenario import load_scenario
from d2caf_sitl.scenario_bounds import contact_parameter

__all__ = ["WorldProcess", "main"]


_DOWN_RETRY_S = 2.0
"""An instance that did not answer is left alone this long (wall seconds)."""


class WorldProcess:
    """The MCM world over RPC; :meth:`run` until SIGTERM (see the module documentation)."""

    def __init__(self, plan: Mapping[str, Any]) -> None:
        self.plan = plan
        self.scenario = load_scenario(plan["scenario"])
        self.time_scale = float(plan["time_scale"])
        self.epoch = float(plan["epoch"])
        self.sim = Simulation(int(plan["seed"]))  # the same seeded streams as ``d2caf sim``
        self.world = self.scenario.build_world(self.sim.rng("world"))
        self.sonar = self.scenario.make_sonar()
        self.sensor = self.scenario.make_reacquisition_sensor()
        self.instances: dict[str, dict[str, Any]] = dict(plan["instances"])
        self.clients = {
            name: RpcClient(spec["rpc"], timeout_s=2.0) for name, spec in self.instances.items()
        }
        self.contacts: list[Contact] = []
        self.tasks: dict[str, dict[str, Any]] = {}
        self.states: dict[str, str] = {}
        self.vehicles: dict[str, dict[str, Any]] = {
            name: {
                "distance_m": 0.0,
                "energy_used_wh": None,
                "tasks_completed": 0,
                "position": None,
                "first_energy_pct": None,
                "phase": None,
                "task_id": None,
                "reported": False,
            }
            for name in plan["vehicles"]
        }
        self.busy_s = 0.0
        self.duplicate_effort_s = 0.0
        self.mission_complete_s: float | None = None
        self.errors: list[str] = []
        self.clock_zero_s: float | None = None
        """The shared clock's mission seconds when the mission began (mission time 0)."""
        self.pending: list[_Injection] = []
        """Tasks no instance took yet (every one was down): injected at a later poll."""
        self._track: dict[str, tuple[float, float, float]] = {}
        self._last_poll_s: float | None = None
        self._last_sense_s = -math.inf
        self._stopping = False
        self._down_until: dict[str, float] = {}  # instance -> monotonic time to try it again
        self._last_on_task: dict[str, tuple[str, str, tuple[float, float, float]]] = {}
        """task -> (instance, vehicle, position) when last seen running it."""
        self.trees = TreeWatch(self.scenario)
        """The clearance's tree as the instances list it (d2caf_sitl.clearance_process)."""

    def clock_s(self) -> float:
        """The scaled clock every process of the squad shares (mission seconds since its epoch)."""
        return (time.time() - self.epoch) * self.time_scale

    def now_s(self) -> float:
        """Mission time: since the mission began (0 before)."""
        return 0.0 if self.clock_zero_s is None else self.clock_s() - self.clock_zero_s

    def stop(self) -> None:
        self._stopping = True

    def _call(self, instance: str, method: str, params: Any = None) -> Any:
        if time.monotonic() < self._down_until.get(instance, 0.0):
            return None  # did not answer a moment ago: do not wait for it on every poll
        try:
            return self.clients[instance].call(method, params)
        except D2cafError as exc:  # an instance down (killed, restarting): try again later
            self.errors.append(f"{instance} {method}: {exc}")
            del self.errors[:-20]
            self._down_until[instance] = time.monotonic() + _DOWN_RETRY_S
            # a DEALER that missed an answer is fine to reuse; a fresh one avoids stale replies
            self.clients[instance].close()
            self.clients[instance] = RpcClient(self.instances[instance]["rpc"], timeout_s=2.0)
            return None

    def _inject(self, injection: _Injection) -> bool:
        """Inject a task on its instance (the vehicle's own, as its sensor would), else on the
        operator's, else on any instance that answers; recorded once one takes it. False: none
        answered (it stays in :attr:`pending`)."""
        targets = [injection.instance, str(self.plan["mission_instance"]), *self.instances]
        for target in dict.fromkeys(targets):
            task = self._call(target, "tasks.inject", injection.params)
            if task is not None:
                task_id = str(task["id"]) if "id" in task else _task_key(task["task_id"])
                self._record(task_id, str(injection.params["task_type"]), injection.contact)
                return True
        if injection not in self.pending:
            self.pending.append(injection)
            self._log("inject_waits", task_type=injection.params["task_type"])
        return False

    def _inject_pending(self) -> None:
        for injection in list(self.pending):
            if self._inject(injection):
                self.pending.remove(injection)

    def _task(
        self,
        instance: str,
        kind: str,
        east_m: float,
        north_m: float,
        contact: Contact | None,
        **extra: Any,
    ) -> None:
        params = {"task_type": kind, "east_m": east_m, "north_m": north_m, **extra}
        self._inject(_Injection(instance, params, contact))

    def _log(self, event: str, **fields: Any) -> None:
        print(json.dumps({"event": event, **fields, "t_s": round(self.now_s(), 1)}), flush=True)

    def _record(self, task_id: str, kind: str, contact: Contact | None) -> None:
        self.tasks[task_id] = {
            "type": kind,
            "contact": None if contact is None else contact.id,
            "object": None if contact is None else contact.object_id,
            "created_s": round(self.now_s(), 1),
            "done_s": None,
        }
        self.states[task_id] = "open"

    def start_mission(self) -> None:
        """Mission time 0: the operator's survey tasks, one strip of the area per surveyor;
        for ``mission: clearance``, the one clearance task (the squad decomposes it)."""
        self.clock_zero_s = self.clock_s()
        if self.scenario.mission == "clearance":
            lane_spacing_m = float(self.plan["lane_spacing_m"])
            params = clearance_params(self.scenario, lane_spacing_m)
            target = str(self.plan["mission_instance"])
            self._inject(_Injection(target, params))
            return
        surveyors = [v for v in self.scenario.vehicles if "survey" in v.capabilities]
        if not surveyors:
            return
        area = self.scenario.area
        width = area.width_m / len(surveyors)
        target = str(self.plan["mission_instance"])
        for strip in range(len(surveyors)):
            self._task(
                target,
                "survey",
                area.east_min_m + width * (strip + 0.5),
                (area.north_min_m + area.north_max_m) / 2.0,
                None,
                area={"width_m": width, "length_m": area.height_m},
                parameter=round(float(self.plan["lane_spacing_m"])),
            )

    def poll(self) -> None:
        self._inject_pending()
        now = self.now_s()
        dt = 0.0 if self._last_poll_s is None else now - self._last_poll_s
        self._last_poll_s = now
        positions: dict[str, list[float]] = {}
        working: dict[str, int] = {}
        for instance, spec in self.instances.items():
            if not spec.get("agents"):
                continue
            status = self._call(instance, "instance.status")
            if status is None:
                continue
            for agent in status["agents"]:
                name = agent["name"]
                if name not in self.vehicles:
                    continue
                self._vehicle(instance, name, agent, positions)
                if agent["phase"] == "running" and agent["task_id"] is not None:
                    working[agent["task_id"]] = working.get(agent["task_id"], 0) + 1
        for count in working.values():
            self.busy_s += count * dt
            self.duplicate_effort_s += (count - 1) * dt
        if positions:
            with contextlib.suppress(D2cafError):
                broker_control(str(self.plan["broker"]), {"positions": positions}, timeout_s=1.0)
        if now - self._last_sense_s >= float(self.plan["sensor_period_s"]):
            self._last_sense_s = now
            self._sense(now)
        self._states()

    def _vehicle(
        self, instance: str, name: str, agent: Mapping[str, Any], positions: dict[str, list[float]]
    ) -> None:
        record = self.vehicles[name]
        spec = self.plan["vehicles"][name]
        status = agent.get("status")
        if status is not None:
            where = (float(status["east_m"]), float(status["north_m"]), float(status["depth_m"]))
            last = record["position"]
            if last is not None:
                record["distance_m"] += math.hypot(where[0] - last[0], where[1] - last[1])
            record["position"] = where
            record["reported"] = True
            energy = status.get("energy_pct")
            if energy is not None and spec.get("battery_wh"):
                if record["first_energy_pct"] is None:
                    record["first_energy_pct"] = float(energy)
                used = (record["first_energy_pct"] - float(energy)) / 100.0 * spec["battery_wh"]
                record["energy_used_wh"] = max(0.0, used)
            if spec.get("place_on_broker"):
                positions[str(spec["node"])] = list(where)
        phase, task_id = agent["phase"], agent["task_id"]
        if phase == "running" and task_id is not None and record["position"] is not None:
            self._last_on_task[task_id] = (instance, name, record["position"])
        if (phase, task_id) != (record["phase"], record["task_id"]):
            record["phase"], record["task_id"] = phase, task_id
            print(json.dumps({"event": "vehicle_task", "vehicle": name, "task": task_id,
                              "phase": phase, "t_s": round(self.now_s(), 1)}), flush=True)  # fmt: skip
            if phase == "done" and task_id is not None:
                record["tasks_completed"] += 1
                self._finished(instance, name, task_id)

    def _finished(
        self,
        instance: str,
        vehicle: str,
        task_id: str,
        position: tuple[float, float, float] | None = None,
    ) -> None:
        """A task seen done: a reacquisition is classified where the vehicle is (``position``:
        where it was last seen on the task, when its done phase was not seen)."""
        task = self.tasks.get(task_id)
        if task is None or task["done_s"] is not None:
            return
        task["done_s"] = round(self.now_s(), 1)
        contact = next((c for c in self.contacts if c.id == task["contact"]), None)
        if position is None:
            position = self.vehicles[vehicle]["position"]
        if task["type"] in ("identify", NEUTRALIZE):
            self._follow_up(instance, task, contact)
            return
        if task["type"] != "reacquire" or contact is None or position is None:
            return
        verdict = self.sensor.inspect(self.world, contact, position[:2], self.sim.rng("sensor"))
        print(json.dumps({"event": "classified", "vehicle": vehicle, "contact": contact.id,
                          "mine_like": verdict.mine_like}), flush=True)  # fmt: skip
        if verdict.mine_like:
            self._task(
                instance,
                "identify",
                contact.east_m,
                contact.north_m,
                contact,
                parameter=contact_parameter(contact.id),
            )

    def _follow_up(self, instance: str, task: Mapping[str, Any], contact: Contact | None) -> None:
        """An identify of a true mine done: a neutralize (when a vehicle can); a neutralize
        done: its mine leaves the world (as in the simulator, d2caf_sitl.clearance)."""
        if contact is None or contact.object_id is None:
            return
        if task["type"] == NEUTRALIZE:
            if self.world.neutralize(contact.object_id):
                self._log("neutralized", contact=contact.id, object=contact.object_id)
            return
        if self.world.object(contact.object_id).is_mine and can_neutralize(self.scenario):
            self._task(
                instance,
                NEUTRALIZE,
                contact.east_m,
                contact.north_m,
                contact,
                parameter=contact.id % 1024,
            )

    def _sense(self, now: float) -> None:
        for name, spec in self.plan["vehicles"].items():
            if spec["role"] != "survey":
                continue
            record = self.vehicles[name]
            where = record["position"]
            if where is None:
                continue
            last = self._track.get(name)
            self._track[name] = (where[0], where[1], now)
            task = self.tasks.get(record["task_id"] or "")
            surveying = (
                record["phase"] == "running" and task is not None and task["type"] == "survey"
            )
            if last is None or not surveying:
                continue
            segment = TrackSegment(last[0], last[1], where[0], where[1], last[2], now)
            for contact in self.sonar.detect(self.world, segment, self.sim.rng("sonar")):
                if any(
                    math.hypot(c.east_m - contact.east_m, c.north_m - contact.north_m) < 10.0
                    for c in self.contacts
                ):
                    continue  # the vehicle's contact fusion: seen already
                self.contacts.append(contact)
                self._task(
                    spec["instance"],
                    "reacquire",
                    contact.east_m,
                    contact.north_m,
                    contact,
                    parameter=contact_parameter(contact.id),
                )

    def _states(self) -> None:
        known: dict[str, list[str]] = {}
        for instance in self.instances:
            listed = self._call(instance, "tasks.list")
            self.trees.heard(listed or [])
            for task in listed or []:
                known.setdefault(_task_key(task["id"]), []).append(str(task["state"]))
        for task_id, task_type in self.trees.new_children(self.tasks):  # a clearance's boxes
            self._record(task_id, task_type, None)
        for task_id, states in known.items():
            if task_id in self.states:
                self.states[task_id] = most_advanced([self.states[task_id], *states])
        # done, but its vehicle's done phase fell between two polls (or its instance died, or
        # this process, starved on a loaded machine, never saw it on the task): classify it
        # before the mission can be complete, at the contact, where a reacquire ends with its
        # dwell (d2caf.plans); where the vehicle was last seen on it may be on the way there
        for task_id, task in list(self.tasks.items()):  # a classification may add a task
            if self.states[task_id] != "done" or task["done_s"] is not None:
                continue
            mission = (str(self.plan["mission_instance"]), "", (0.0, 0.0, 0.0))
            instance, vehicle, where = self._last_on_task.get(task_id, mission)
            contact = next((c for c in self.contacts if c.id == task["contact"]), None)
            if contact is not None:
                where = (contact.east_m, contact.north_m, where[2])
            self._finished(instance, vehicle, task_id, position=where)
        if (
            self.mission_complete_s is None
            and self.tasks
            and not self.pending
            and all(self.states[t] in ("done", "cancelled") for t in self.tasks)
        ):
            self.mission_complete_s = round(self.now_s(), 1)
            print(json.dumps({"event": "mission_complete", "tasks": len(self.tasks),
                                  "t_s": self.mission_complete_s}), flush=True)  # fmt: skip

    def state(self) -> dict[str, Any]:
        mines = {obj.id for obj in self.world.mines}
        identified = {
            t["object"]
            for key, t in self.tasks.items()
            if t["type"] == "identify" and t["object"] in mines and self.states[key] == "done"
        }
        return {
            "clock_zero_s": self.clock_zero_s,
            "mission_s": round(self.now_s(), 1),
            "mission_complete_s": self.mission_complete_s,
            "waiting_injections": len(self.pending),
            "tasks": {key: {**t, "state": self.states[key]} for key, t in self.tasks.items()},
            "mines": {
                "true": len(mines),
                "detected": len({c.object_id for c in self.contacts if c.object_id in mines}),
                "identified": len(identified),
                "contacts": len(self.contacts),
                "neutralized": len(self.world.neutralized),
            },
            "task_tree": self.trees.report(self.tasks, self.states),
            "busy_s": round(self.busy_s, 1),
            "duplicate_effort_s": round(self.duplicate_effort_s, 1),
            "vehicles": {
                name: {
                    "distance_m": round(v["distance_m"], 1) if v["reported"] else None,
                    "energy_used_wh": None
                    if v["energy_used_wh"] is None
                    else round(v["energy_used_wh"], 1),
                    "tasks_completed": v["tasks_completed"],
                }
                for name, v in self.vehicles.items()
            },
            "errors": self.errors[-5:],
        }

    def _write(self) -> None:
        path = Path(self.plan["state_path"])
        scratch = path.with_suffix(".tmp")
        scratch.write_text(json.dumps(self.state(), indent=1), encoding="utf-8")
        os.replace(scratch, path)

    def run(self) -> None:
        poll_s = float(self.plan.get("poll_s", 0.25))
        self.start_mission()
        self._write()  # the launcher starts mission time (and the fault plan) from this
        while not self._stopping:
            started = time.monotonic()
            self.poll()
            self._write()
            time.sleep(max(0.0, poll_s - (time.monotonic() - started)))
        self._states()  # the last word, which the report reads: every task's latest state
        self._write()
        for client in self.clients.values():
            client.close()


@dataclass(eq=False)
class _Injection:
    """A task for the world to inject: on ``instance`` if it answers."""

    instance: str
    params: dict[str, Any]
    contact: Contact | None = None


def _task_key(value: Any) -> str:
    if isinstance(value, Mapping):
        return f"{value['creator']}/{value['sequence']}"
    return str(value)


def main(argv: Sequence[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    if len(args) != 1:
        print("usage: python -m d2caf_sitl.world_process PLAN.json", file=sys.stderr)
        return 2
    try:
        world = WorldProcess(json.loads(Path(args[0]).read_text(encoding="utf-8")))
    except (OSError, ValueError, KeyError, D2cafError) as exc:
        print(f"world: error: {exc}", file=sys.stderr)
        return 1
    signal.signal(signal.SIGTERM, lambda *_: world.stop())
    signal.signal(signal.SIGINT, lambda *_: world.stop())
    print("world: running", flush=True)
    world.run()
    return 0


if __name__ == "__main__":
    sys.exit(main())
