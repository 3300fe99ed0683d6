"""`select2plan record fpv`: drive the agent by typing command numbers, say why, and store each
step in the experiential memory (how the paper built its 25-episode FPV memory).

The terminal cannot show images, so the current annotated frame (command overlay + compass) is
written to ``<out>/current.png`` after every step: keep it open in an image viewer that reloads.
Each step becomes one record (setting fpv): the frame, the annotated frame, the answer JSON
(``current_command``, ``next_command``, ``objects`` with their bearings, ``explanation``). A
step is stored once the next command is known (its ``next_command``), so stopping loses at most
the step being typed.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any


def record(env: Any, spec: Any, memory_dir: str | Path, *, embedder_spec: str = "classical",
           out: str | Path = "record-out", commands: Any = None, max_steps: int = 25,
           ask: Callable[[str], str] = input, say: Callable[[str], None] = print) -> int:
    """Run one recorded episode; returns the number of steps stored."""
    import cv2

    from select2plan.annotate.fpv import CommandSet, annotate_fpv
    from select2plan.embedders import get_embedder
    from select2plan.memory import ExperientialMemory, Record
    from select2plan.memory.episodic import EpisodicMemory
    from select2plan.planners.fpv import bearing_of

    cmds = commands or CommandSet.default()
    embedder = get_embedder(embedder_spec)
    outp = Path(out)
    outp.mkdir(parents=True, exist_ok=True)
    episode = spec.episode_id or f"{spec.scene}:{spec.target}"
    obs = env.reset(spec)
    episodic = EpisodicMemory(commands=cmds)
    pending: dict[str, Any] | None = None
    stored = 0
    say(f"recording episode {episode}: find a {spec.target} in {spec.scene}. Commands:")
    for c in sorted(cmds.commands):
        say(f"  {c} = {cmds.describe(c)}")
    with ExperientialMemory.open_or_create(memory_dir, embedder, spec=embedder_spec) as mem:

        def store(item: dict[str, Any], next_command: int) -> None:
            nonlocal stored
            item["answer"]["next_command"] = next_command
            rec = Record(uid=f"fpv-recording:{episode}/{item['step']}", setting="fpv",
                         image=item["frame"], annotated_image=item["annotated"],
                         room=spec.scene, camera="agent", source="robot",
                         goal={"target": spec.target}, answer=item["answer"],
                         explanation=item["answer"]["explanation"], episode=episode,
                         step=item["step"], tags=("fpv-recording", spec.scene_type))
            mem.add([rec], embedder.embed([item["frame"]]))
            stored += 1

        for t in range(max_steps):
            ann = annotate_fpv(obs.frame, cmds, compass_inset=episodic.compass.draw())
            cv2.imwrite(str(outp / "current.png"), ann.image)
            seen = {o.object_type: round(bearing_of(obs.agent, o.position), 1)
                    for o in obs.visible_objects(env.visibility_distance)}
            say(f"step {t}: in view {json.dumps(seen) if seen else 'nothing'}; "
                f"frame: {outp / 'current.png'}")
            try:
                while True:
                    raw = ask("command> ").strip()
                    try:
                        cmd = int(raw)
                        cmds.actions(cmd)
                        break
                    except ValueError:
                        say(f"  not a command: {raw!r}; type one of {sorted(cmds.commands)}")
                why = ask("why> ").strip()
            except EOFError:  # input ended: keep what was typed, end the episode
                say("input ended")
                break
            if pending is not None:
                store(pending, cmd)
            pending = {"step": t, "frame": obs.frame, "annotated": ann.image,
                       "answer": {"current_command": cmd,
                                  "objects": [{"name": k, "bearing": v} for k, v in seen.items()],
                                  "explanation": why}}
            if cmds.is_done(cmd):
                break
            for action, kw in cmds.actions(cmd):
                obs = env.step(action, **kw)
                if not obs.last_action_success:
                    say(f"  {action} failed: {obs.error_message}")
            episodic.update(cmd, cmds.actions(cmd), seen)
        if pending is not None:
            store(pending, 0)
    found = any(o.object_type == spec.target for o in obs.visible_objects(env.visibility_distance))
    say(f"stored {stored} steps in {memory_dir}; the {spec.target} is "
        f"{'in view' if found else 'not in view'} at the end")
    return stored


def main_record(args: Any) -> int:
    """The CLI entry: pick the environment and the episode, then record."""
    from select2plan.envs.fpv_base import TEST_OBJECTS, TRAIN_OBJECTS

    if args.env == "offline":
        from select2plan.envs.fpv_offline import OfflineFPVEnv

        env = OfflineFPVEnv(seed=args.seed)
    else:
        from select2plan.envs.ai2thor_env import AI2ThorEnv

        env = AI2ThorEnv()
    objects = TRAIN_OBJECTS if args.objects == "known" else TEST_OBJECTS
    eps = env.episodes(scene_types=[args.scene_type], objects=objects, scenes=args.scenes,
                       n=args.episode + 1, seed=args.seed)
    try:
        record(env, eps[args.episode], args.memory, embedder_spec=args.embedder, out=args.out,
               max_steps=args.max_steps)
    finally:
        env.close()
    return 0
