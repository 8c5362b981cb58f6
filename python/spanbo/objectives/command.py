"""An external program as the objective.

``command`` is a template such as ``"mycfd --A {A} --k {k}"``; the design variables are
substituted by name (repr precision), the program runs in ``workdir``, and its last
non-empty stdout line is either a number or a JSON object holding the objective
under ``key``. A non-zero exit, a timeout or unreadable output is a failed
evaluation with the tail of stderr as its reason, never a crash of the optimiser.
"""

from __future__ import annotations

import json
import math
import shlex
import subprocess
import time

from .base import Evaluation, Objective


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
    ):
        self.command = command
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
        return self.command.format(**{k: repr(float(v)) for k, v in x.items()})

    def __call__(self, x):
        cmd = self.render(x)
        env = None
        if self.threads:
            import os

            env = dict(
                os.environ,
                OMP_NUM_THREADS=str(self.threads),
                RAYON_NUM_THREADS=str(self.threads),
                SPANBO_THREADS=str(self.threads),
            )
        t0 = time.time()
        try:
            proc = subprocess.run(
                cmd if self.shell else shlex.split(cmd),
                shell=self.shell,
                capture_output=True,
                text=True,
                timeout=self.timeout,
                cwd=self.workdir,
                env=env,
                stdin=subprocess.DEVNULL,
            )
        except subprocess.TimeoutExpired as e:
            err = e.stderr.decode() if isinstance(e.stderr, bytes) else (e.stderr or "")
            return Evaluation.failed(f"timeout after {self.timeout:g} s: {_tail(err)}".strip())
        except OSError as e:
            return Evaluation.failed(f"cannot run {cmd!r}: {e}")
        wall = time.time() - t0
        if proc.returncode != 0:
            return Evaluation.failed(
                f"exit code {proc.returncode}: {_tail(proc.stderr)}", command_wall_s=wall
            )
        lines = [ln for ln in proc.stdout.splitlines() if ln.strip()]
        if not lines:
            return Evaluation.failed(f"no output on stdout: {_tail(proc.stderr)}")
        last = lines[-1].strip()
        info = {}
        try:
            if last.startswith("{"):
                obj = json.loads(last)
                if self.key not in obj:
                    return Evaluation.failed(f"output JSON has no key {self.key!r}: {last[:200]}")
                value = float(obj[self.key])
                info = {k: v for k, v in obj.items() if isinstance(v, int | float | str)}
            else:
                value = float(last)
        except (ValueError, TypeError) as e:
            return Evaluation.failed(f"cannot read the objective from {last[:200]!r}: {e}")
        if not math.isfinite(value):
            return Evaluation.failed(f"objective is not finite: {value}")
        info.pop(self.key, None)
        return Evaluation(self.sign * value, info=info)
