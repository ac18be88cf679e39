"""Shared plumbing of the evaluation / deployment command-line tools: user errors.

A problem the user can fix (a missing or corrupt file, a checkpoint or motion that does
not fit) prints one line ``<prog>: error: <message>`` to stderr and exits with status 2,
no traceback (the convention of ``mugen-train``). This module imports neither torch nor
mujoco, so ``mugen-deploy`` can use it on a robot computer.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from collections.abc import Callable

EXIT_USAGE = 2


class UserError(Exception):
    """A problem with the command line, files or data that the user can fix."""


def _user_error_types() -> tuple[type[BaseException], ...]:
    """UserError, FileNotFoundError and the package's own error types that are already
    imported (importing them here would pull torch into ``mugen-deploy``)."""
    types: list[type[BaseException]] = [UserError, FileNotFoundError, IsADirectoryError, PermissionError]
    for module, names in (("mugen_rl.checkpoints", ["CheckpointError"]), ("mugen_rl.config", ["ConfigError"]),
                          ("mugen_gym.tasks", ["UnknownTaskError"]), ("mugen_gym.motion.clip", ["MotionFormatError"]),
                          ("mugen_gym.robot", ["RobotDescriptionError"]), ("mugen_rl.export", ["ExportError"]),
                          ("mugen_gym.deploy.sim2sim", ["DeployError"]),
                          ("mugen_gym.deploy.reference", ["ReferenceFormatError"])):
        mod = sys.modules.get(module)
        types += [getattr(mod, n) for n in names if mod is not None and hasattr(mod, n)]
    return tuple(types)


def check_display(instead: str) -> None:
    """A `UserError` (ending with `instead`, what to do without one) where Linux has no display
    for MuJoCo's viewer."""
    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise UserError(f"--viewer needs a display (DISPLAY is not set); {instead}")


def first_line(err: BaseException) -> str:
    if isinstance(err, OSError) and err.filename and err.strerror:
        return f"{err.filename}: {err.strerror}"
    if isinstance(err, OSError) and err.strerror:
        return f"{err.strerror} ({type(err).__name__})"
    text = str(err.args[0]) if isinstance(err, KeyError) and err.args else str(err)
    lines = text.strip().splitlines()
    return lines[0] if lines else type(err).__name__


def run_cli(prog: str, fn: Callable[[], int], interrupted: str = "interrupted") -> int:
    """Run `fn`; user errors become one line on stderr and exit status 2; Ctrl-C prints
    ``<prog>: <interrupted>`` and exits with 130."""
    try:
        return fn()
    except KeyboardInterrupt:
        print(f"{prog}: {interrupted}", file=sys.stderr)
        return 130
    except Exception as e:  # noqa: BLE001 - re-raised unless it is a user error
        if isinstance(e, _user_error_types()) or is_disk_error(e):
            print(f"{prog}: error: {first_line(e)}", file=sys.stderr)
            return EXIT_USAGE
        raise


def is_disk_error(err: BaseException) -> bool:
    """A full disk, a read-only or forbidden place to write: the user's to fix, not a bug."""
    import errno

    return isinstance(err, OSError) and err.errno in (errno.ENOSPC, errno.EROFS, errno.EACCES, errno.EDQUOT)


def check_writable(path: str, what: str) -> None:
    """`UserError` unless files can be created at `path` (a folder, or a file's folder; it need
    not exist yet): checked before a long run rather than at its end."""
    import os

    folder = os.path.abspath(path)
    while not os.path.exists(folder):
        parent = os.path.dirname(folder)
        if parent == folder:
            break
        folder = parent
    if os.path.exists(folder) and not os.path.isdir(folder):
        raise UserError(f"{what} {path}: {folder} is a file, not a folder")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise UserError(f"{what} {path}: cannot write in {folder} (read-only or no permission)")


def code_walk(codes: list[int], limit: int = 40) -> str:
    """Run-length summary of a sequence of code indices: ``12 x8 -> 40 x5 -> ...``."""
    runs: list[list[int]] = []
    for c in codes:
        if runs and runs[-1][0] == c:
            runs[-1][1] += 1
        else:
            runs.append([c, 1])
    text = " -> ".join(f"{c} x{n}" for c, n in runs[:limit])
    if len(runs) > limit:
        text += f" -> ... ({len(runs) - limit} more runs)"
    return f"{len(runs)} runs over {len(codes)} steps, {len({c for c, _ in runs})} distinct codes: {text}"


def parse_command(text: str) -> tuple[float, float, float]:
    """``"vx,vy,yaw_rate"`` -> three floats, or an argparse error naming what was expected."""
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        values = ()
    if len(values) != 3 or not all(math.isfinite(v) for v in values):
        raise argparse.ArgumentTypeError(f"expected VX,VY,YAW_RATE (three finite numbers: m/s, m/s, rad/s), "
                                         f"got {text!r}")
    return values


def task_clip_library(task_name: str, clip: str, motion_dir: str | None = None):
    """(MotionLibrary of that one clip, its name): a task's clip as `task_clip` finds it."""
    from mugen_gym.motion.library import MotionLibrary, default_cache_dir
    from mugen_gym.robot import Robot

    found, _ = task_clip(task_name, clip, motion_dir)
    return MotionLibrary.from_clips([found], Robot.default(), cache_dir=default_cache_dir()), found.name


def task_clip(task_name: str, clip: str, motion_dir: str | None = None):
    """(MotionClip, split) of a task's clip named by its spec (``walk_straight``, as in
    `mugen_gym.tasks`) or by its clip name (``walk_straight[0:1590]``)."""
    from mugen_gym.tasks import get_task

    task = get_task(task_name)
    splits = [(split, task.motions(split)) for split in ("train", "test", "disjoint")]
    for split, specs in splits:
        if clip in specs:
            return task.clips(split, motion_dir)[specs.index(clip)], split
    for split, specs in splits:
        for c in task.clips(split, motion_dir) if specs else []:
            if c.name == clip:
                return c, split
    raise UserError(f"task {task_name!r} has no clip {clip!r}; its clips: "
                    f"{', '.join(spec for _, specs in splits for spec in specs)}")
