"""Scripted privileged-state experts on the `pd_ee_delta_pos` controller (no motion planner).

Each expert is a small phase machine over the TCP, object and goal positions. Actions are
[dx, dy, dz, gripper] in [-1, 1]; 1 unit of translation asks for 0.1 m of TCP motion, gripper 1 is
open and -1 closed. An expert is also a `Policy` (the oracle row of tables): it ignores pixels.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

OPEN, CLOSED = 1.0, -1.0
UNIT = 0.1  # metres of TCP motion per unit of action
CUBE_HALF = 0.02


def move(tcp: np.ndarray, target: np.ndarray, gripper: float, gain: float = 1.0) -> np.ndarray:
    """A clipped proportional step of the TCP towards `target`."""
    delta = np.clip(gain * (target - tcp) / UNIT, -1.0, 1.0)
    return np.r_[delta, gripper].astype(np.float32)


def axis_of(quat: np.ndarray, axis: int = 0) -> np.ndarray:
    """The world direction of a body's local axis (0 = x) for a wxyz quaternion."""
    w, x, y, z = quat
    rows = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )
    return rows[:, axis]


@dataclass
class _Expert:
    """Shared state: the current phase and how long it has lasted."""

    phase: str = "start"
    ticks: int = 0
    memory: dict[str, Any] = field(default_factory=dict)

    def goto(self, phase: str) -> None:
        self.phase, self.ticks = phase, 0


class PickExpert(_Expert):
    """Above the cube, down, close, carry to the goal and hold there (PickCube)."""

    def step(self, s: dict[str, Any]) -> np.ndarray:
        tcp, obj, goal = s["tcp_pos"], s["obj_pos"], s["goal_pos"]
        self.ticks += 1
        if self.phase == "start":
            self.goto("above")
        if self.phase == "above":
            target = obj + [0, 0, 0.06]
            if np.linalg.norm((tcp - target)[:2]) < 0.01:
                self.goto("descend")
            return move(tcp, target, OPEN, 1.5)
        if self.phase == "descend":
            target = obj + [0, 0, 0.002]
            if abs(tcp[2] - target[2]) < 0.008 or self.ticks > 25:
                self.goto("grasp")
            return move(tcp, target, OPEN, 1.5)
        if self.phase == "grasp":
            if self.ticks >= 6:
                self.goto("carry")
            return move(tcp, tcp, CLOSED)
        if not s["is_grasped"] and self.ticks > 5 and obj[2] < 0.03:
            self.goto("above")  # dropped it: try again
            return move(tcp, tcp, OPEN)
        return move(tcp, goal, CLOSED, 2.0)


class PushExpert(_Expert):
    """Behind the cube on the line to the goal, low, then push along the line (Push/PullCube)."""

    standoff = 0.045

    def step(self, s: dict[str, Any]) -> np.ndarray:
        tcp, obj, goal = s["tcp_pos"], s["obj_pos"], s["goal_pos"]
        self.ticks += 1
        to_goal = (goal - obj)[:2]
        direction = to_goal / max(np.linalg.norm(to_goal), 1e-6)
        behind = obj[:2] - direction * self.standoff
        if self.phase == "start":
            self.goto("lift")
        if self.phase == "lift":
            if tcp[2] > 0.06 or self.ticks > 10:
                self.goto("over")
            return move(tcp, np.r_[tcp[:2], 0.08], CLOSED, 1.5)
        if self.phase == "over":
            target = np.r_[behind, 0.08]
            if np.linalg.norm(tcp - target) < 0.01:
                self.goto("lower")
            return move(tcp, target, CLOSED, 1.5)
        if self.phase == "lower":
            target = np.r_[behind, 0.018]
            if abs(tcp[2] - target[2]) < 0.006 or self.ticks > 20:
                self.goto("push")
            return move(tcp, target, CLOSED, 1.5)
        # Push: aim the TCP at where it will stand when the cube sits on the goal centre, and
        # correct sideways so the cube stays on the line from TCP to goal.
        offset = tcp[:2] - behind
        lateral = offset - direction * np.dot(offset, direction)
        if np.linalg.norm(lateral) > 0.02:
            self.goto("lift")  # slipped off the cube: go around again
            return move(tcp, np.r_[tcp[:2], 0.08], CLOSED)
        end = goal[:2] - direction * self.standoff
        target = np.r_[end - lateral, 0.018]
        return move(tcp, target, CLOSED, 0.9)


class StackExpert(_Expert):
    """Pick the red cube, carry it above the green one, lower, release, back off (StackCube).

    `rest` is where the object's centre rests once placed: `rest_height` above the goal's origin
    here; subclasses place elsewhere. The object is carried `clearance` above its resting place.
    """

    rest_height = 2 * CUBE_HALF
    clearance = 0.03
    lower_gain = 1.0

    def __init__(self) -> None:
        super().__init__()
        self.pick = PickExpert()

    def rest(self, s: dict[str, Any]) -> np.ndarray:
        return s["goal_pos"] + [0.0, 0.0, self.rest_height]

    def step(self, s: dict[str, Any]) -> np.ndarray:
        tcp, obj = s["tcp_pos"], s["obj_pos"]
        self.ticks += 1
        if self.phase == "start":
            self.goto("pick")
        if self.phase == "pick":
            if not (s["is_grasped"] and obj[2] > 0.07):
                return self.pick.step({**s, "goal_pos": np.r_[obj[:2], 0.12]})
            self.goto("over")
        if self.phase in ("over", "lower") and not s["is_grasped"]:
            self.pick = PickExpert()
            self.goto("pick")
            return move(tcp, tcp, OPEN)
        rest = self.rest(s)
        if self.phase == "over":
            goal = rest + [0.0, 0.0, self.clearance]
            if np.linalg.norm((obj - goal)[:2]) < 0.005:
                self.goto("lower")
            return move(tcp, tcp + (goal - obj), CLOSED, 1.5)
        if self.phase == "lower":
            goal = rest + [0.0, 0.0, 0.002]
            if obj[2] - goal[2] < 0.004 or self.ticks > 25:
                self.goto("release")
            return move(tcp, tcp + (goal - obj), CLOSED, self.lower_gain)
        if self.phase == "release":
            if self.ticks >= 5:
                self.goto("retreat")
            return move(tcp, tcp, OPEN)
        return move(tcp, tcp + [0, 0, 0.05], OPEN, 1.0)


class PlaceSphereExpert(StackExpert):
    """Pick the blue sphere, lower it into the shallow bin, release, back off (PlaceSphere).

    The sphere (radius 2 cm) rests on the bin's 5 mm floor, whose origin is 2.5 mm up.
    """

    rest_height = 0.0025 + 0.02


class _PlaceAt(StackExpert):
    """StackExpert placing the object's centre at `rest_fn(state)`."""

    def __init__(self, rest_fn: Any, clearance: float = 0.03, lower_gain: float = 1.0) -> None:
        super().__init__()
        self.rest_fn, self.clearance, self.lower_gain = rest_fn, clearance, lower_gain

    def rest(self, s: dict[str, Any]) -> np.ndarray:
        return self.rest_fn(s)


class PyramidExpert(_Expert):
    """Place the red cube beside the green one, then the blue cube across both (StackPyramid).

    The red cube goes `gap` from the green one's centre, on the side farthest from the blue
    cube; the blue cube's centre then rests above the midpoint of the two, one cube higher.
    """

    gap = 0.058

    def __init__(self) -> None:
        super().__init__()
        # Carried above the other cubes, lowered gently: a fast descent swings the cube sideways
        # into the green one.
        self.first = _PlaceAt(self._beside, clearance=0.06, lower_gain=0.4)
        self.second = _PlaceAt(self._across)

    def _beside(self, s: dict[str, Any]) -> np.ndarray:
        return np.r_[s["goal_pos"][:2] + self.gap * self.memory["side"], CUBE_HALF]

    def _across(self, s: dict[str, Any]) -> np.ndarray:
        a, b = s["red_pos"], s["goal_pos"]
        return np.r_[(a[:2] + b[:2]) / 2, max(a[2], b[2]) + 2 * CUBE_HALF]

    def step(self, s: dict[str, Any]) -> np.ndarray:
        self.ticks += 1
        if self.phase == "start":
            self.memory["side"] = self._side(s)
            self.goto("first")
        if self.phase == "first":
            if self.first.phase == "retreat" and s["tcp_pos"][2] > s["obj_pos"][2] + 0.05:
                self.goto("second")
            else:
                return self.first.step(s)
        blue = {**s, "obj_pos": s["cubeC_pos"], "is_grasped": s["cubeC_grasped"]}
        return self.second.step({**blue, "red_pos": s["obj_pos"]})

    def _side(self, s: dict[str, Any]) -> np.ndarray:
        """World +y or -y from the green cube (across the fingers' closing axis, so no finger
        reaches towards the green cube), whichever spot lies farther from the blue cube; +x or
        -x when the blue cube is near both."""
        b, c = s["goal_pos"][:2], s["cubeC_pos"][:2]
        for dirs in (np.array([[0.0, 1.0], [0.0, -1.0]]), np.array([[1.0, 0.0], [-1.0, 0.0]])):
            spots = b + self.gap * dirs
            score = np.linalg.norm(spots - c, axis=1) - 0.5 * np.linalg.norm(spots, axis=1)
            best = int(np.argmax(score))
            if np.linalg.norm(spots[best] - c) > 0.07:
                return dirs[best]
        return dirs[best]


class LiftPegExpert(_Expert):
    """Grasp the lying peg across its width near one end with a light grip, lift that end and
    swing it over the other end, which stays on the table: the peg turns in the fingers until
    it stands upright on that end (LiftPegUpright; the hand is turned a quarter turn at the
    start so that the fingers close across the peg, see the task's adapter)."""

    grip_offset = 0.10  # along the peg from its centre (half length 0.12)
    half_length = 0.12
    grip = 0.0  # gripper action while carrying: light enough for the peg to turn in it
    reach_x = 0.15  # beyond this x the hand cannot hold the peg upright

    def step(self, s: dict[str, Any]) -> np.ndarray:
        tcp, obj = s["tcp_pos"], s["obj_pos"]
        self.ticks += 1
        axis = axis_of(s["obj_quat"])
        if self.phase == "start":
            self._plan(obj, axis)
        if self.phase.startswith("fetch"):
            return self._fetch(tcp, obj)
        if self.phase in ("above", "descend", "grasp"):
            return self._grasp(tcp, self.memory["grasp"][:2], "", "swing")
        reach = self.half_length + self.grip_offset  # from the foot to the grasp
        if self.phase == "swing":  # along the circle about the foot, 6 degrees a step
            angle = min(np.pi / 2, self.ticks * np.pi / 30)
            back = np.r_[-self.memory["foot_dir"], 0.0]
            target = self.memory["foot"] + reach * (np.cos(angle) * back + [0, 0, np.sin(angle)])
            if angle >= np.pi / 2:
                self.goto("stand")
            return move(tcp, target, self.grip, 1.0)
        # Stand: the grasp straight above the lower end, the peg's centre at its half length.
        low_end = obj + self.half_length * axis * (1 if axis[2] < 0 else -1)
        return move(tcp, np.r_[low_end[:2], reach + 0.002], self.grip, 0.6)

    def _plan(self, obj: np.ndarray, axis: np.ndarray) -> None:
        """Grasp near the near end, stand the peg on its far end; a peg whose far end lies
        beyond `reach_x` is first fetched nearer."""
        axis = axis if axis[0] > 0 else -axis
        far = obj[0] + self.half_length * axis[0]
        if far > self.reach_x:
            self.memory["fetch"] = obj - [far - self.reach_x + 0.01, 0.0, 0.0]
            self.goto("fetch_above")
            return
        self.memory["grasp"] = obj - self.grip_offset * axis
        self.memory["foot"] = obj + self.half_length * axis
        self.memory["foot_dir"] = axis[:2] / np.linalg.norm(axis[:2])
        self.goto("above")

    def _grasp(self, tcp: np.ndarray, xy: np.ndarray, prefix: str, then: str) -> np.ndarray:
        """Open above `xy`, down to the peg's mid-height, close (phases `<prefix>above`,
        `<prefix>descend`, `<prefix>grasp`); then phase `then`."""
        stage = self.phase.removeprefix(prefix)
        if stage == "above":
            target = np.r_[xy, 0.08]
            if np.linalg.norm(tcp[:2] - xy) < 0.008:
                self.goto(prefix + "descend")
            return move(tcp, target, OPEN, 1.5)
        if stage == "descend":
            if abs(tcp[2] - 0.025) < 0.006 or self.ticks > 20:
                self.goto(prefix + "grasp")
            return move(tcp, np.r_[xy, 0.025], OPEN, 1.5)
        if self.ticks >= 5:
            self.goto(then)
        return move(tcp, tcp, CLOSED)

    def _fetch(self, tcp: np.ndarray, obj: np.ndarray) -> np.ndarray:
        """A peg whose far end lies out of reach is first carried, held at its middle, towards
        the robot (`memory["fetch"]`: where its centre goes); then the episode starts over."""
        spot = self.memory["fetch"]
        if self.phase in ("fetch_above", "fetch_descend", "fetch_grasp"):
            return self._grasp(tcp, obj[:2], "fetch_", "fetch_carry")
        if self.phase == "fetch_carry":
            if np.linalg.norm((obj - spot)[:2]) < 0.01:
                self.goto("fetch_release")
            return move(tcp, tcp + np.r_[(spot - obj)[:2], 0.035 - obj[2]], CLOSED, 1.0)
        if self.phase == "fetch_release":
            if self.ticks >= 4:
                self.goto("fetch_up")
            return move(tcp, tcp, OPEN)
        if tcp[2] > 0.07:
            self.goto("start")
        return move(tcp, np.r_[tcp[:2], 0.08], OPEN, 1.5)


class PokeExpert(_Expert):
    """Slide the blue peg sideways into line with the red cube, then push the peg from its tail
    so that its head pokes the cube onto the target, and hold still (PokeCube).

    The peg lies along world x with its head at +x; the cube and the target lie ahead of it.
    Every push is made with the closed fingertips at the peg's mid-height, never grasping.
    """

    half_length, half_width, finger = 0.12, 0.025, 0.012
    low, high, standoff = 0.02, 0.08, 0.02

    def step(self, s: dict[str, Any]) -> np.ndarray:
        tcp, peg, cube, goal = s["tcp_pos"], s["peg_pos"], s["obj_pos"], s["goal_pos"]
        self.ticks += 1
        if self.phase == "start":
            self.goto("behind" if abs(peg[1] - cube[1]) < 0.005 else "beside")
        if self.phase == "beside":  # beside the peg, on the side away from the cube's line
            side = self.memory.setdefault("side", np.sign(cube[1] - peg[1]))
            gap = self.half_width + self.finger + self.standoff
            return self._via(tcp, np.r_[peg[0], peg[1] - side * gap], "sideways")
        axis = axis_of(s["peg_quat"])
        if self.phase == "sideways":
            side = self.memory["side"]
            if (cube[1] - peg[1]) * side < 0.003 or self.ticks > 40:
                self.goto("behind")
                return move(tcp, np.r_[tcp[:2], self.high], CLOSED, 1.5)
            # Pushing nearer the end that lags turns the peg back parallel to x.
            along = float(np.clip(-side * 0.5 * axis[1], -0.08, 0.08))
            y = cube[1] - side * (self.half_width + self.finger)
            return move(tcp, np.r_[peg[0] + along, y, self.low], CLOSED, 0.8)
        if self.phase == "behind":  # behind the tail, on the cube's line
            x = peg[0] - self.half_length - self.finger - self.standoff
            return self._via(tcp, np.r_[x, peg[1]], "push")
        if self.phase == "push":
            left = goal[0] - 0.015 - cube[0]
            if left <= 0:
                self.goto("hold")
            else:
                step = min(0.03, left + 0.005)
                return move(tcp, self._push_target(peg, axis, cube, step), CLOSED, 1.0)
        return move(tcp, tcp, CLOSED, 0.0)

    def _push_target(
        self, peg: np.ndarray, axis: np.ndarray, cube: np.ndarray, step: float
    ) -> np.ndarray:
        """`step` ahead of the tail along the peg, steered: pushing the tail off its axis turns
        the peg, towards a heading that brings its head back onto the cube's line."""
        heading = float(np.arctan2(axis[1], axis[0]))
        head_error = (peg + self.half_length * axis)[1] - cube[1]
        wanted = float(np.clip(-2.0 * head_error, -0.15, 0.15))
        offset = float(np.clip(0.1 * (heading - wanted), -0.015, 0.015))
        normal = np.array([-axis[1], axis[0], 0.0])
        tail = peg - (self.half_length + self.finger) * axis
        target = tail + offset * normal + step * axis
        return np.r_[target[:2], self.low]

    def _via(self, tcp: np.ndarray, xy: np.ndarray, then: str) -> np.ndarray:
        """Up to the safe height, over `xy` (fixed once reached), down to the pushing height;
        then phase `then`."""
        spot = self.memory.get("spot")
        if spot is None:
            if tcp[2] < self.high - 0.02 and np.linalg.norm(tcp[:2] - xy) > 0.01:
                return move(tcp, np.r_[tcp[:2], self.high], CLOSED, 1.5)
            if np.linalg.norm(tcp[:2] - xy) < 0.006:
                self.memory["spot"] = xy
            return move(tcp, np.r_[xy, self.high], CLOSED, 1.5)
        if abs(tcp[2] - self.low) < 0.005 or self.ticks > 40:
            del self.memory["spot"]
            self.goto(then)
        return move(tcp, np.r_[spot, self.low], CLOSED, 1.5)
