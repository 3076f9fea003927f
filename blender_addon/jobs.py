"""Background dataset renders: `opacify run` in a separate process, so the UI never freezes.

Inside a Blender binary the job is another headless Blender running generator/blender_entry.py;
with the bpy module it is `python -m generator.cli`. Both run the same generator code. Progress
arrives as JSON lines (`--progress jsonl`); cancelling stops the process, and re-running resumes.
"""

import json
import os
import queue
import subprocess
import sys
import threading
from collections import deque

import bpy


def command(recipe, out, *, samples, seed, resolution=None, render_samples=None, overwrite=False) -> list[str]:
    args = [
        "run",
        str(recipe),
        "--out",
        str(out),
        "--samples",
        str(samples),
        "--seed",
        str(seed),
        "--progress",
        "jsonl",
    ]
    if resolution:
        args += ["--resolution", f"{resolution[0]}x{resolution[1]}"]
    if render_samples:
        args += ["--render-samples", str(render_samples)]
    if overwrite:
        args.append("--overwrite")
    if bpy.app.binary_path:  # a real Blender: run a headless one on the entry script
        from generator import blender_entry

        return [
            bpy.app.binary_path,
            "-b",
            "--factory-startup",
            "--python-use-system-env",
            "--python-exit-code",
            "2",
            "-P",
            blender_entry.__file__,
            "--",
            *args,
        ]
    return [sys.executable, "-m", "generator.cli", *args]


class DatasetJob:
    def __init__(self, argv: list[str]):
        env = dict(os.environ)
        if bpy.app.binary_path:  # the child Blender must find generator and its deps where we do
            own = bpy.utils.resource_path("LOCAL")
            env["PYTHONPATH"] = os.pathsep.join(p for p in sys.path if p and not p.startswith(own))
        self.process = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
        self.events: queue.Queue = queue.Queue()
        self.stderr: deque = deque(maxlen=20)
        self.planned, self.done = 0, 0
        threading.Thread(target=self._read_stdout, daemon=True).start()
        threading.Thread(target=self._read_stderr, daemon=True).start()

    def _read_stdout(self):
        for line in self.process.stdout:
            try:
                self.events.put(json.loads(line))
            except json.JSONDecodeError:
                pass

    def _read_stderr(self):
        for line in self.process.stderr:
            self.stderr.append(line.rstrip())

    def poll(self) -> float:
        """Consume progress events; returns the fraction done."""
        while not self.events.empty():
            event = self.events.get()
            if event.get("event") == "start":
                self.planned, self.done = event["planned"], event["done"]
            elif event.get("event") == "sample":
                self.done += 1
        return self.done / self.planned if self.planned else 0.0

    @property
    def finished(self) -> bool:
        return self.process.poll() is not None

    def cancel(self) -> None:
        if self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.process.kill()

    def error(self) -> str:
        lines = [ln for ln in self.stderr if ln.strip()]
        return lines[-1] if lines else f"exit code {self.process.returncode}"
