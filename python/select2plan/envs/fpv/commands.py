"""The FPV command vocabulary: command numbers -> AI2-THOR action sequences (paper, "Adaptations
to the FPV Setting").

The default set (:meth:`CommandSet.default`): 4 = ``MOVE_FORWARD``; 1/2/3 turn left by 90/60/30
degrees and 5/6/7 right by 30/60/90, each followed by a step forward; 8 = ``LOOK_UP``,
9 = ``LOOK_DOWN`` (camera tilt); 0 = ``DONE``. 1-7 are drawn on the overlay semicircle
(:func:`select2plan.annotate.fpv.annotate_fpv`), 8/9/0 are explained in the prompt. Which number
does what is configuration (JSON: :meth:`CommandSet.to_json` / :meth:`CommandSet.from_json`),
not code. A low layer: memory, prompts, planners and the evaluation import it; it imports no
drawing code.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from select2plan.errors import InputError

#: One simulator action: its AI2-THOR name and keyword arguments (``("RotateLeft",
#: {"degrees": 30.0})``).
Action = tuple[str, dict[str, Any]]

ACTION_NAMES = ("MoveAhead", "RotateLeft", "RotateRight", "LookUp", "LookDown", "Done")
_NEEDS_DEGREES = ("RotateLeft", "RotateRight", "LookUp", "LookDown")
DEFAULT_DRAWN = (1, 2, 3, 4, 5, 6, 7)


def _check_action(command: int, action: Any) -> Action:
    """Normalise one action to ``(name, kwargs)``; InputError naming the command."""
    if isinstance(action, str):
        name, kwargs = action, {}
    elif isinstance(action, Sequence) and len(action) in (1, 2):
        name = action[0]
        raw = action[1] if len(action) == 2 else None
        try:
            kwargs = dict(raw) if raw is not None else {}
        except (TypeError, ValueError):
            raise InputError(f"commands[{command}]: action arguments must be a mapping, "
                             f"got {raw!r}") from None
    else:
        raise InputError(f"commands[{command}]: an action is (name, kwargs), got {action!r}")
    if name not in ACTION_NAMES:
        raise InputError(f"commands[{command}]: unknown action {name!r} (known: "
                         f"{', '.join(ACTION_NAMES)})")
    if name in _NEEDS_DEGREES:
        deg = kwargs.get("degrees")
        if (isinstance(deg, bool) or not isinstance(deg, int | float)
                or not math.isfinite(deg) or deg < 0):
            raise InputError(f"commands[{command}]: {name} needs degrees >= 0, got {deg!r}")
        kwargs["degrees"] = float(deg)
    return (str(name), kwargs)


def _as_number(value: Any, where: str) -> int:
    """``int(value)`` (names and drawn accept ``"4"`` as JSON keys do); InputError naming
    ``where`` when it is no number."""
    try:
        return int(value)
    except (TypeError, ValueError):
        raise InputError(f"{where}: {value!r} is not a command number") from None


@dataclass(frozen=True)
class CommandSet:
    """Command numbers -> AI2-THOR action sequences, their names, and which are drawn.

    ``commands`` maps each number to its actions (``(name, kwargs)``, e.g.
    ``("RotateLeft", {"degrees": 30.0})``), ``names`` to a short name for the prompt
    (``"TURN_LEFT_30"``), ``drawn`` lists the numbers on the overlay semicircle, left to right.
    """

    commands: Mapping[int, tuple[Action, ...]]
    names: Mapping[int, str]
    drawn: tuple[int, ...] = DEFAULT_DRAWN

    def __post_init__(self) -> None:
        if not isinstance(self.commands, Mapping):
            raise InputError(f"commands: expected a mapping, got {type(self.commands).__name__}")
        if not isinstance(self.names, Mapping):
            raise InputError(f"names: expected a mapping, got {type(self.names).__name__}")
        cmds: dict[int, tuple[Action, ...]] = {}
        for k, acts in self.commands.items():
            if isinstance(k, bool) or not isinstance(k, int | np.integer):
                raise InputError(f"commands: command numbers must be integers, got {k!r}")
            num = int(k)
            if not isinstance(acts, Sequence) or isinstance(acts, str) or not acts:
                raise InputError(f"commands[{k}]: expected a non-empty list of actions")
            cmds[num] = tuple(_check_action(num, a) for a in acts)
        if not cmds:
            raise InputError("commands: at least one command is needed")
        names = {_as_number(k, "names"): str(v) for k, v in self.names.items()}
        for k in cmds:
            names.setdefault(k, f"COMMAND_{k}")
        extra = sorted(set(names) - set(cmds))
        if extra:
            raise InputError(f"names: commands {extra} have a name but no actions")
        if not isinstance(self.drawn, Sequence) or isinstance(self.drawn, str):
            raise InputError(f"drawn: expected a list of command numbers, got {self.drawn!r}")
        drawn = tuple(_as_number(v, "drawn") for v in self.drawn)
        unknown = [v for v in drawn if v not in cmds]
        if unknown or len(set(drawn)) != len(drawn):
            raise InputError(f"drawn: {list(drawn)} must be distinct known commands "
                             f"(unknown: {unknown})")
        object.__setattr__(self, "commands", dict(sorted(cmds.items())))
        object.__setattr__(self, "names", {k: names[k] for k in sorted(cmds)})
        object.__setattr__(self, "drawn", drawn)

    @classmethod
    def default(cls, turn_degrees: Sequence[float] = (30.0, 60.0, 90.0),
                look_degrees: float = 30.0, *, forward_after_turn: bool = True) -> CommandSet:
        """The paper's overlay: 1/2/3 = left by ``turn_degrees[2]/[1]/[0]``, 4 = forward,
        5/6/7 = right by ``turn_degrees[0]/[1]/[2]`` (each then MoveAhead unless
        ``forward_after_turn=False``), 8 = LOOK_UP, 9 = LOOK_DOWN by ``look_degrees``, 0 = DONE."""
        if len(turn_degrees) != 3:
            raise InputError(f"turn_degrees: expected 3 angles, got {list(turn_degrees)}")
        t = [float(v) for v in turn_degrees]
        step: tuple[Action, ...] = (("MoveAhead", {}),) if forward_after_turn else ()
        commands: dict[int, tuple[Action, ...]] = {0: (("Done", {}),), 4: (("MoveAhead", {}),)}
        names = {0: "DONE", 4: "MOVE_FORWARD", 8: "LOOK_UP", 9: "LOOK_DOWN"}
        for i, deg in enumerate(t):
            left, right = 3 - i, 5 + i
            commands[left] = (("RotateLeft", {"degrees": deg}), *step)
            commands[right] = (("RotateRight", {"degrees": deg}), *step)
            names[left], names[right] = f"TURN_LEFT_{deg:g}", f"TURN_RIGHT_{deg:g}"
        commands[8] = (("LookUp", {"degrees": float(look_degrees)}),)
        commands[9] = (("LookDown", {"degrees": float(look_degrees)}),)
        return cls(commands, names)

    def actions(self, command: int) -> list[Action]:
        """The AI2-THOR actions of ``command`` (fresh copies); InputError for an unknown one."""
        if isinstance(command, bool) or not isinstance(command, int | np.integer):
            raise InputError(f"command: expected an integer, got {command!r}")
        try:
            acts = self.commands[int(command)]
        except KeyError:
            raise InputError(f"command {command} is unknown (known: "
                             f"{sorted(self.commands)})") from None
        return [(n, dict(kw)) for n, kw in acts]

    def name(self, command: int) -> str:
        """The command's prompt name (``"MOVE_FORWARD"``); InputError for an unknown one."""
        self.actions(command)
        return self.names[int(command)]

    def turn(self, command: int) -> float:
        """Net yaw change of ``command`` in degrees (positive = right, clockwise from above)."""
        return turn_of(self.actions(command))

    def is_done(self, command: int) -> bool:
        """Whether ``command`` ends the episode (its actions include ``Done``)."""
        return any(n == "Done" for n, _ in self.actions(command))

    def describe(self, command: int) -> str:
        """Human wording of what ``command`` does, for the prompt."""
        parts = []
        for n, kw in self.actions(command):
            d = f"{kw.get('degrees', 0.0):g}"
            parts.append({"MoveAhead": "move forward one step",
                          "RotateLeft": f"turn left {d} degrees",
                          "RotateRight": f"turn right {d} degrees",
                          "LookUp": f"tilt the camera up {d} degrees",
                          "LookDown": f"tilt the camera down {d} degrees",
                          "Done": "stop: the target is in view and close"}[n])
        return ", then ".join(parts)

    def to_json(self) -> dict[str, Any]:
        """A JSON-ready dict (``from_json`` reads it back)."""
        return {"commands": {str(k): {"name": self.names[k],
                                      "actions": [[n, dict(kw)] for n, kw in v]}
                             for k, v in self.commands.items()},
                "drawn": list(self.drawn)}

    @classmethod
    def from_json(cls, data: Mapping[str, Any] | str | Path) -> CommandSet:
        """From :meth:`to_json`'s dict, a JSON string, or a path to a JSON file (a file that
        cannot be read raises OSError; malformed content InputError naming what is wrong)."""
        source = "command set"
        if isinstance(data, Path) or (isinstance(data, str) and not data.lstrip().startswith("{")):
            source = f"command set {str(data)!r}"
            data = _parse_json(Path(data).read_text(), source)
        elif isinstance(data, str):
            data = _parse_json(data, source)
        if not isinstance(data, Mapping) or not isinstance(data.get("commands"), Mapping):
            raise InputError(f"{source}: expected {{'commands': {{...}}, 'drawn': [...]}}")
        commands: dict[int, tuple[Any, ...]] = {}
        names: dict[int, str] = {}
        for k, v in data["commands"].items():
            try:
                num = int(k)
            except ValueError:
                raise InputError(f"commands: {k!r} is not a command number") from None
            if not isinstance(v, Mapping) or "actions" not in v:
                raise InputError(f"commands[{k}]: expected {{'name': ..., 'actions': [...]}}")
            acts = v["actions"]
            if not isinstance(acts, list):
                raise InputError(f"commands[{k}]: 'actions' must be a list, got {acts!r}")
            commands[num] = tuple(tuple(a) if isinstance(a, list) else a for a in acts)
            if "name" in v:
                names[num] = str(v["name"])
        drawn = data.get("drawn", DEFAULT_DRAWN)
        if not isinstance(drawn, list | tuple):
            raise InputError(f"drawn: expected a list of command numbers, got {drawn!r}")
        return cls(commands, names, tuple(drawn))


def _parse_json(text: str, source: str) -> Any:
    """``json.loads`` with an InputError naming ``source`` and the position of the defect."""
    try:
        return json.loads(text)
    except json.JSONDecodeError as e:
        raise InputError(f"{source}: not valid JSON ({e})") from None


def turn_of(actions: Sequence[Action]) -> float:
    """Net yaw change of an action sequence in degrees (RotateRight +, RotateLeft -)."""
    total = 0.0
    for name, kw in actions:
        if name == "RotateRight":
            total += float(kw.get("degrees", 0.0))
        elif name == "RotateLeft":
            total -= float(kw.get("degrees", 0.0))
    return total


__all__ = ["ACTION_NAMES", "DEFAULT_DRAWN", "Action", "CommandSet", "turn_of"]
