"""A ``python`` for tests that start many short stage processes: the heavy imports once.

Each stage's Hydra app (``pipelines/<stage>.py``) spends about ten seconds on 2 cores
importing torch, Lightning and MLflow before it reads its configuration. :class:`WarmPython`
starts a server that imports them (and the stage modules) once, then forks one child per
command. The child takes the caller's command line, working directory, environment and
standard streams, runs the script as ``__main__`` the way ``python <script>`` does (its folder
first on ``sys.path``, ``atexit`` handlers at the end) and exits with the script's status,
which the caller exits with. So a command still runs in a process of its own, with its own
arguments, exit status and output; only the imports are shared.

:attr:`WarmPython.bin` holds a ``python`` to put first on ``PATH`` (``dvc repro`` runs the
stages' ``python pipelines/<stage>.py``); :meth:`WarmPython.run` runs one command like
``subprocess.run([sys.executable, script, ...])``. A command line other than
``python <file>.py ...`` (an option first, ``-m``, ``-c``) runs the real interpreter.

Only the standard library at module level: the ``python`` shim runs this file with ``-S``.
"""

from __future__ import annotations

import atexit
import importlib
import json
import os
import runpy
import select
import shlex
import signal
import socket
import struct
import subprocess
import sys
import threading
import traceback

# What the stages import: torch, Lightning, MLflow, Hydra and every stage module.
STAGE_MODULES = (
    "torch",
    "lightning",
    "mlflow",
    "hydra",
    "omegaconf",
    "dynocc.config.compose",
    "dynocc.stages.check_config",
    "dynocc.stages.simulate",
    "dynocc.stages.preprocess",
    "dynocc.stages.train_segmenter",
    "dynocc.stages.generate_masks",
    "dynocc.stages.segmenter_ablation",
    "dynocc.stages.train_predictor",
    "dynocc.stages.evaluate",
)


def _recv_exact(conn: socket.socket, size: int) -> bytes:
    data = b""
    while len(data) < size:
        chunk = conn.recv(size - len(data))
        if not chunk:
            raise ConnectionError("the other end closed the connection")
        data += chunk
    return data


def _exit_code(code) -> int:
    """The status ``sys.exit(code)`` gives a process."""
    if code is None:
        return 0
    if isinstance(code, int):
        return code & 0xFF
    print(code, file=sys.stderr)
    return 1


def _child(request: dict, fds: list[int]) -> None:
    """Run the request's script in this (forked) process, then exit; never returns."""
    code = 1
    try:
        for target, fd in enumerate(fds):
            os.dup2(fd, target)
            os.close(fd)
        os.chdir(request["cwd"])
        os.environ.clear()
        os.environ.update(request["env"])
        if "numpy" in sys.modules:  # a process of its own draws its own global seed
            sys.modules["numpy"].random.seed()
        script = request["argv"][0]
        sys.argv = list(request["argv"])
        sys.path[0] = os.path.dirname(os.path.abspath(script))
        try:
            runpy.run_path(script, run_name="__main__")
            code = 0
        except SystemExit as exit_:
            code = _exit_code(exit_.code)
        except BaseException:
            traceback.print_exc()
            code = 1
        threading._shutdown()  # as the interpreter does: join non-daemon threads first
        atexit._run_exitfuncs()
    finally:
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except Exception:
                pass
        os._exit(code)


_running: list[int] = []  # the command's pid while one runs


def _kill_running(*_) -> None:
    """Kill the running command's process group (SIGTERM to the server, then exit)."""
    for pid in _running:
        try:
            os.killpg(pid, signal.SIGKILL)
        except OSError:
            pass
    os._exit(0)


def _wait_for(pid: int, conn: socket.socket) -> int:
    """The command's exit status; if the caller hangs up first (killed, timed out), the
    command's process group is killed and -SIGKILL returned."""
    while True:
        done, status = os.waitpid(pid, os.WNOHANG)
        if done:
            return os.waitstatus_to_exitcode(status)
        readable, _, _ = select.select([conn], [], [], 0.2)
        if readable and not conn.recv(1, socket.MSG_PEEK):  # end of stream: a hang-up
            os.killpg(pid, signal.SIGKILL)
            os.waitpid(pid, 0)
            return -signal.SIGKILL


def serve(sock_path: str, modules: list[str]) -> None:
    """Import ``modules``, then run each request that arrives on ``sock_path``, one at a time."""
    signal.signal(signal.SIGTERM, _kill_running)
    for name in modules:
        importlib.import_module(name)
    listener = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    listener.bind(sock_path)
    listener.listen(16)
    print("ready", flush=True)
    while True:
        conn, _ = listener.accept()
        with conn:
            header, fds, _, _ = socket.recv_fds(conn, 8, 3)
            (size,) = struct.unpack("!Q", header)
            request = json.loads(_recv_exact(conn, size))
            pid = os.fork()
            if pid == 0:
                signal.signal(signal.SIGTERM, signal.SIG_DFL)
                os.setsid()  # a process group of its own, killed whole with the caller
                listener.close()
                conn.close()
                _child(request, fds)
            _running[:] = [pid]
            for fd in fds:
                os.close(fd)
            code = _wait_for(pid, conn)
            _running.clear()
            try:
                conn.sendall(struct.pack("!i", code if code >= 0 else 128 - code))
            except OSError:
                pass  # the caller is gone


def client(sock_path: str, argv: list[str]) -> int:
    """Run ``python *argv`` in the server's fork; its exit status."""
    if not argv or argv[0].startswith("-") or not argv[0].endswith(".py"):
        os.execv(sys.executable, [sys.executable, *argv])
    request = json.dumps({"argv": argv, "cwd": os.getcwd(), "env": dict(os.environ)}).encode()
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as conn:
        conn.connect(sock_path)
        socket.send_fds(conn, [struct.pack("!Q", len(request))], [0, 1, 2])
        conn.sendall(request)
        (code,) = struct.unpack("!i", _recv_exact(conn, 4))
    return code


class WarmPython:
    """The server and its ``python`` shim under ``folder``, with ``env`` (``PYTHONPATH`` says
    which ``dynocc`` the stages import). Use as a context manager; :meth:`close` stops it."""

    def __init__(self, folder, env: dict[str, str], modules=STAGE_MODULES):
        folder = os.fspath(folder)
        os.makedirs(folder, exist_ok=True)
        # a short path: a Unix socket's path is limited to about 100 bytes
        self.socket = os.path.join(
            os.environ.get("XDG_RUNTIME_DIR") or "/tmp", f"dynocc-warm-{os.getpid()}-{id(self)}"
        )
        self.bin = os.path.join(folder, "bin")
        os.makedirs(self.bin, exist_ok=True)
        shim = os.path.join(self.bin, "python")
        command = [sys.executable, "-S", os.path.abspath(__file__), "client", self.socket]
        with open(shim, "w") as out:
            out.write(f'#!/bin/sh\nexec {shlex.join(command)} "$@"\n')
        os.chmod(shim, 0o755)
        self._log = os.path.join(folder, "server.log")
        with open(self._log, "w") as log:
            self._server = subprocess.Popen(
                [sys.executable, os.path.abspath(__file__), "serve", self.socket, *modules],
                env=env,
                stdin=subprocess.DEVNULL,
                stdout=subprocess.PIPE,
                stderr=log,
                text=True,
            )
        if self._server.stdout.readline().strip() != "ready":
            self._server.wait()
            with open(self._log) as log:
                raise RuntimeError(f"the warm interpreter did not start:\n{log.read()}")

    def run(self, argv: list[str], **kwargs) -> subprocess.CompletedProcess:
        """``subprocess.run([python, *argv], **kwargs)`` through the shim."""
        return subprocess.run([os.path.join(self.bin, "python"), *argv], **kwargs)

    def close(self) -> None:
        self._server.terminate()  # the server kills a command still running, then exits
        try:
            self._server.wait(timeout=30)
        except subprocess.TimeoutExpired:
            self._server.kill()
            self._server.wait()
        self._server.stdout.close()
        if os.path.exists(self.socket):
            os.unlink(self.socket)

    def __enter__(self) -> WarmPython:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


if __name__ == "__main__":
    if sys.argv[1] == "serve":
        serve(sys.argv[2], sys.argv[3:])
    else:
        sys.exit(client(sys.argv[2], sys.argv[3:]))
