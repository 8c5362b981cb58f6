"""An external program as the objective.

``command`` is a template such as ``"mycfd --A {A} --k {k}"``; the design variables are
substituted by name (repr precision), and fixed ``fields`` (a multi-fidelity campaign's
``{fidelity}``: the level's name) as they are; the program runs in ``workdir``, and its last
non-empty stdout line is either a number or a JSON object holding the objective
under ``key``. A non-zero exit, a timeout or unreadable output is a failed
evaluation with the tail of stderr as its reason, never a crash of the optimiser.
"""

from __future__ import annotations

import json
import math
import os
import shlex
import shutil
import string
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from ..exits import ConfigError, require, short
from ..threads import limit_threads
from .base import Evaluation, Objective
from .registry import Build, Kind, register


@dataclass(frozen=True)
class CommandSettings:
    """``[objective.command]``: the program and how its result is read. ``timeout``:
    seconds, 0 = none; ``shell``: run the command through /bin/sh instead of
    splitting it into words; ``sense``: "max" or "min" (the history holds the value
    maximised)."""

    command: str = ""
    key: str = "objective"
    timeout: float = 0.0
    shell: bool = False
    workdir: str = ""
    sense: str = "max"

    def validate(self, key: str) -> None:
        require(bool(self.command.strip()), f"{key}.command", "required for kind = 'command'")
        require(
            math.isfinite(self.timeout) and self.timeout >= 0,
            f"{key}.timeout",
            "must be >= 0 seconds and finite (0 = none)",
        )
        require(self.sense in ("max", "min"), f"{key}.sense", "must be 'max' or 'min'")


_SUPERVISE = str(Path(__file__).with_name("supervise.py"))


def _stop(proc: subprocess.Popen) -> None:
    """Stop a running command: SIGTERM to its supervisor, which stops everything the
    command started (SIGTERM, then SIGKILL after its grace period) and exits; SIGKILL
    to a supervisor that has not gone within a few seconds more."""
    proc.terminate()
    try:
        proc.wait(5)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def _read(f) -> str:
    f.seek(0)
    return f.read().decode("utf-8", errors="replace")


def _tail(text: str, n: int = 400) -> str:
    text = " | ".join(line for line in text.strip().splitlines()[-5:] if line.strip())
    return text[-n:]


class Command(Objective):
    def __init__(
        self,
        command: str,
        names: tuple[str, ...],
        bounds,
        key: str = "objective",
        timeout: float | None = None,
        shell: bool = False,
        workdir: str | None = None,
        sense: str = "max",
        deterministic: bool = True,
        fields: dict[str, str] | None = None,
    ):
        self.command = command
        self.fields = dict(fields or {})  # fixed placeholders, such as {fidelity}
        self.names = tuple(names)
        self.default_bounds = tuple(tuple(b) for b in bounds)
        self.key = key
        self.timeout = timeout
        self.shell = shell
        self.workdir = workdir
        self.sign = 1.0 if sense == "max" else -1.0
        self.deterministic = deterministic
        self.threads = None

    def set_threads(self, n: int) -> None:
        self.threads = int(n)

    def render(self, x: dict[str, float]) -> str:
        return self.command.format(**{k: repr(float(v)) for k, v in x.items()}, **self.fields)

    def __call__(self, x):
        cmd = self.render(x)
        env = None
        if self.threads:
            env = limit_threads(self.threads, dict(os.environ))
        argv = ["/bin/sh", "-c", cmd] if self.shell else shlex.split(cmd)
        if not argv:
            return Evaluation.failed("the command is empty")
        if os.name == "posix":  # the command and its children stop with the evaluation
            argv = [sys.executable, "-I", _SUPERVISE, str(os.getpid()), *argv]
        t0 = time.time()
        # output goes to files, not pipes: the evaluation ends when the command's main
        # process exits, even if a child it left behind still holds a copy of stdout
        with tempfile.TemporaryFile() as fout, tempfile.TemporaryFile() as ferr:
            try:
                proc = subprocess.Popen(
                    argv,
                    stdout=fout,
                    stderr=ferr,
                    cwd=self.workdir,
                    env=env,
                    stdin=subprocess.DEVNULL,
                )
            except OSError as e:
                return Evaluation.failed(f"cannot run {cmd[:200]!r}: {e}")
            try:
                proc.wait(timeout=self.timeout)
            except subprocess.TimeoutExpired:
                _stop(proc)
                return Evaluation.failed(
                    f"timeout after {self.timeout:g} s: {_tail(_read(ferr))}".strip()
                )
            except BaseException:  # SIGTERM as SystemExit, Ctrl-C: stop the command too
                _stop(proc)
                raise
            out, err = _read(fout), _read(ferr)
        wall = time.time() - t0
        if proc.returncode != 0:
            return Evaluation.failed(
                f"exit code {proc.returncode}: {_tail(err)}", command_wall_s=wall
            )
        lines = [ln for ln in out.splitlines() if ln.strip()]
        if not lines:
            return Evaluation.failed(f"no output on stdout: {_tail(err)}")
        last = lines[-1].strip()
        info = {}
        try:
            if last.startswith("{"):
                obj = json.loads(last)
                if self.key not in obj:
                    return Evaluation.failed(f"output JSON has no key {self.key!r}: {last[:200]}")
                raw = obj[self.key]
                if isinstance(raw, bool) or not isinstance(raw, int | float):
                    return Evaluation.failed(
                        f"output JSON's {self.key!r} is not a number: {json.dumps(raw)[:100]}"
                    )
                value = float(raw)
                info = {k: v for k, v in obj.items() if isinstance(v, int | float | str)}
            else:
                value = float(last)
        except (ValueError, TypeError) as e:
            return Evaluation.failed(f"cannot read the objective from {last[:200]!r}: {e}")
        if not math.isfinite(value):
            return Evaluation.failed(f"objective is not finite: {value}")
        info.pop(self.key, None)
        return Evaluation(self.sign * value, info=info)


def _build(o: CommandSettings, b: Build) -> Command:
    return Command(
        o.command,
        b.names,
        b.bounds,
        key=o.key,
        timeout=o.timeout or None,
        shell=o.shell,
        workdir=o.workdir or None,
        sense=o.sense,
        fields=None if b.level is None else {"fidelity": b.level},
    )


def check_template(command: str, variables, levels, key: str) -> None:
    """The command template names only design variables (and ``{fidelity}`` when there
    are levels) and renders (as :meth:`Command.render` does) with every variable at
    its bounds."""
    try:
        used = {f for _, f, _, _ in string.Formatter().parse(command) if f is not None}
    except ValueError as e:
        raise ConfigError(f"{key}: not a template ({e}; write {{{{ and }}}} for braces)") from None
    if "fidelity" in used and not levels:
        raise ConfigError(f"{key}: {{fidelity}} needs the levels of a [fidelity] table")
    unknown = used - {n for n, _, _ in variables} - ({"fidelity"} if levels else set())
    require(
        not unknown,
        key,
        "template names undefined variables: " + ", ".join(sorted(short(u) for u in unknown)),
    )
    extra = {"fidelity": levels[-1]} if levels else {}
    for i in (1, 2):
        try:
            command.format(**{n: repr(float(b[i - 1])) for n, *b in variables}, **extra)
        except (ValueError, KeyError, IndexError, AttributeError, TypeError) as e:
            raise ConfigError(
                f"{key}: cannot fill in the template ({type(e).__name__}: {e})"
            ) from None


def check_program(o: CommandSettings, variables, levels, key: str) -> None:
    """On this machine (a local executor): ``workdir`` exists, and without a shell the
    program is found (by path, or on PATH)."""
    if o.workdir:
        require(Path(o.workdir).is_dir(), f"{key}.workdir", f"no directory {o.workdir!r}")
    if o.shell:
        return
    try:
        extra = {"fidelity": levels[-1]} if levels else {}
        argv = shlex.split(
            o.command.format(**{n: repr(float(lo)) for n, lo, _ in variables}, **extra)
        )
    except ValueError as e:
        raise ConfigError(f"{key}.command: cannot be split into words ({e})") from None
    require(bool(argv), f"{key}.command", "is empty")
    prog = argv[0]
    if os.sep in prog:
        path = Path(o.workdir or ".") / prog
        ok = path.is_file() and os.access(path, os.X_OK)
    else:
        ok = shutil.which(prog) is not None
    require(ok, f"{key}.command", f"no program {short(prog)} (not found or not executable)")


def _check(o: CommandSettings, variables, levels, key: str, local: bool) -> None:
    check_template(o.command, variables, levels, f"{key}.command")
    if local:
        check_program(o, variables, levels, key)


register(Kind("command", CommandSettings, _build, check=_check))
