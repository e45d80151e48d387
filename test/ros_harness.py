"""ROS 2 integration-test harness: isolated environments, real node processes,
and an in-process probe that waits on topics (launch_testing's WaitForTopics
pattern without launch). Nothing here sleeps blindly: every wait polls a
condition and fails with a message when its timeout expires.

- :class:`RosEnv` (the ``ros_env`` fixture in conftest.py): a ROS_DOMAIN_ID
  leased exclusively on this machine (see ``DomainLease`` in
  dar_control/nodes/runtime.py: start at ``1 + (pid*7 + k) mod 101``, then the
  first id whose lock file can be flock-ed), LOCALHOST discovery and
  AMENT_PREFIX_PATH=sys.prefix, applied to ``os.environ`` for in-process rclpy
  and to :attr:`RosEnv.env` for subprocesses.
- :class:`NodeProcess`: a console script or ``python -m module`` as a real
  subprocess, output to a log file, stopped SIGINT → SIGTERM → SIGKILL.
- :class:`TopicProbe`: an rclpy node in its own Context, spun in a thread.
"""
from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any, Callable, Sequence

REPO = Path(__file__).resolve().parents[1]


def wait_until(predicate: Callable[[], Any], timeout: float, what: str,
               interval: float = 0.01) -> Any:
    """Poll ``predicate`` until truthy (returned) or raise TimeoutError naming ``what``."""
    deadline = time.monotonic() + timeout
    ev = threading.Event()
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() >= deadline:
            raise TimeoutError(f"timed out after {timeout:.1f} s waiting for {what}")
        ev.wait(interval)


# ------------------------------------------------------------------ processes
class NodeProcess:
    """A node (or any ROS program) in its own process and session.

    ``NodeProcess.module('dar_control.nodes.controller', '--ros-args', ...)``,
    ``NodeProcess.script('dar-sim', ...)`` or ``NodeProcess([argv...])``.
    stdout and stderr go to ``log_path``. :meth:`stop` returns the exit code.
    """

    def __init__(self, argv: Sequence[str], env: dict[str, str], log_path: str | Path,
                 cwd: str | Path | None = None):
        self.argv = [str(a) for a in argv]
        self.log_path = Path(log_path)
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        self._log = open(self.log_path, "wb")
        env = dict(env)
        env.setdefault("PYTHONUNBUFFERED", "1")
        self.stopped_by: str | None = None
        self.proc = subprocess.Popen(self.argv, env=env, cwd=str(cwd or REPO), stdin=subprocess.DEVNULL,
                                     stdout=self._log, stderr=subprocess.STDOUT,
                                     start_new_session=True)

    @staticmethod
    def module_argv(module: str, *args: str) -> list[str]:
        return [sys.executable, "-m", module, *args]

    @staticmethod
    def script_argv(name: str, *args: str) -> list[str]:
        """A console script of this venv (bin/, or lib/dar_aifo/ per setup.cfg)."""
        for d in (Path(sys.prefix) / "bin", Path(sys.prefix) / "lib" / "dar_aifo"):
            if (d / name).exists():
                return [str(d / name), *args]
        found = shutil.which(name)
        if found is None:
            raise FileNotFoundError(f"console script {name!r} not found in {sys.prefix} or PATH")
        return [found, *args]

    @property
    def pid(self) -> int:
        return self.proc.pid

    @property
    def returncode(self) -> int | None:
        return self.proc.poll()

    def alive(self) -> bool:
        return self.proc.poll() is None

    def output(self) -> str:
        if not self._log.closed:
            self._log.flush()
        return self.log_path.read_text(errors="replace")

    def wait_for_output(self, text: str, timeout: float = 10.0) -> str:
        """Wait until ``text`` appears in the log (fails early if the process died)."""
        def seen() -> bool:
            out = self.output()
            if text in out:
                return True
            if not self.alive():
                raise AssertionError(f"{self.argv} exited ({self.returncode}) before printing "
                                     f"{text!r}; output:\n{out}")
            return False
        wait_until(seen, timeout, f"{text!r} in the output of {self.argv}", interval=0.02)
        return self.output()

    def wait(self, timeout: float) -> int:
        return self.proc.wait(timeout)

    def send_signal(self, sig: int) -> None:
        if self.alive():
            self.proc.send_signal(sig)

    def stop(self, sigint_timeout: float = 10.0, sigterm_timeout: float = 5.0,
             sigkill_timeout: float = 5.0, first: int = signal.SIGINT) -> int:
        """Ask politely, then firmly: ``first`` (SIGINT), SIGTERM, SIGKILL, each with a timeout."""
        steps = [(first, sigint_timeout)]
        if first != signal.SIGTERM:
            steps.append((signal.SIGTERM, sigterm_timeout))
        steps.append((signal.SIGKILL, sigkill_timeout))
        try:
            for sig, timeout in steps:
                if not self.alive():
                    break
                self.proc.send_signal(sig)
                try:
                    self.proc.wait(timeout)
                    self.stopped_by = self.stopped_by or signal.Signals(sig).name
                except subprocess.TimeoutExpired:
                    continue
            return self.proc.wait(sigkill_timeout)
        finally:
            self._log.close()


# ---------------------------------------------------------------------- probe
class TopicProbe:
    """An rclpy node in a private Context, spun in a background thread.

    Subscribe before starting the process under test (topics are volatile):
    ``probe.subscribe(topic, Type)`` then ``probe.wait_for_messages(topic, Type, 5)``.
    """

    def __init__(self, domain_id: int | None = None, name: str = "dar_test_probe"):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions

        self._rclpy = rclpy
        self.context = rclpy.Context()
        if domain_id is None:
            domain_id = int(os.environ.get("ROS_DOMAIN_ID", "0"))
        rclpy.init(context=self.context, domain_id=domain_id,
                   signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node(name, context=self.context)
        self._executor = SingleThreadedExecutor(context=self.context)
        self._executor.add_node(self.node)
        self._cv = threading.Condition()
        self._msgs: dict[str, list[Any]] = {}
        self._subs: dict[str, Any] = {}
        self._pubs: dict[str, Any] = {}
        self._running = True
        self._thread = threading.Thread(target=self._spin, name="dar-probe-spin", daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        while self._running and self.context.ok():
            try:
                self._executor.spin_once(timeout_sec=0.05)
            except Exception:  # shutting down underneath us
                if self._running:
                    raise

    @staticmethod
    def _qos(qos: Any) -> Any:
        if qos is None:
            from dar_control.nodes.topics import STATE_QOS
            return STATE_QOS
        return qos

    # -- subscriptions
    def subscribe(self, topic: str, msgtype: Any, qos: Any = None, raw: bool = False) -> None:
        if topic in self._subs:
            return

        def cb(msg: Any) -> None:
            with self._cv:
                self._msgs[topic].append(msg)
                self._cv.notify_all()
        with self._cv:
            self._msgs[topic] = []
        self._subs[topic] = self.node.create_subscription(msgtype, topic, cb, self._qos(qos), raw=raw)

    def messages(self, topic: str) -> list[Any]:
        with self._cv:
            return list(self._msgs.get(topic, []))

    def clear(self, topic: str) -> None:
        with self._cv:
            self._msgs[topic] = []

    def wait_for_messages(self, topic: str, msgtype: Any, count: int = 1, timeout: float = 10.0,
                          predicate: Callable[[Any], bool] | None = None,
                          qos: Any = None, raw: bool = False) -> list[Any]:
        """The first ``count`` messages (matching ``predicate``) received on ``topic``
        since it was subscribed; TimeoutError with what arrived otherwise."""
        self.subscribe(topic, msgtype, qos, raw)
        deadline = time.monotonic() + timeout

        def matching() -> list[Any]:
            msgs = self._msgs[topic]
            return [m for m in msgs if predicate(m)] if predicate else list(msgs)
        with self._cv:
            while True:
                got = matching()
                if len(got) >= count:
                    return got[:count]
                left = deadline - time.monotonic()
                if left <= 0:
                    raise TimeoutError(f"{topic}: {len(got)} of {count} messages within {timeout:.1f} s "
                                       f"({len(self._msgs[topic])} received in total)")
                self._cv.wait(min(left, 0.1))

    # -- graph
    def wait_for_publishers(self, topic: str, count: int = 1, timeout: float = 10.0) -> int:
        return wait_until(lambda: self.node.count_publishers(topic) >= count and
                          self.node.count_publishers(topic), timeout,
                          f"{count} publisher(s) on {topic}")

    def wait_for_subscribers(self, topic: str, count: int = 1, timeout: float = 10.0) -> int:
        return wait_until(lambda: self.node.count_subscribers(topic) >= count and
                          self.node.count_subscribers(topic), timeout,
                          f"{count} subscriber(s) on {topic}")

    # -- publishing
    def publisher(self, topic: str, msgtype: Any, qos: Any = None) -> Any:
        if topic not in self._pubs:
            self._pubs[topic] = self.node.create_publisher(msgtype, topic, self._qos(qos))
        return self._pubs[topic]

    def publish(self, topic: str, msg: Any, qos: Any = None, wait_for_subscribers: int = 0,
                timeout: float = 10.0) -> None:
        """Publish ``msg``; with ``wait_for_subscribers`` first wait until that many
        subscriptions matched this publisher (else a volatile message is lost)."""
        pub = self.publisher(topic, type(msg), qos)
        if wait_for_subscribers:
            wait_until(lambda: pub.get_subscription_count() >= wait_for_subscribers, timeout,
                       f"{wait_for_subscribers} subscriber(s) matched on {topic}")
        pub.publish(msg)

    # -- services
    def call(self, srv_type: Any, name: str, request: Any, timeout: float = 10.0) -> Any:
        client = self.node.create_client(srv_type, name)
        try:
            if not client.wait_for_service(timeout_sec=timeout):
                raise TimeoutError(f"service {name} not available within {timeout:.1f} s")
            fut = client.call_async(request)
            done = threading.Event()
            fut.add_done_callback(lambda _f: done.set())
            if not done.wait(timeout):
                raise TimeoutError(f"no response from {name} within {timeout:.1f} s")
            return fut.result()
        finally:
            self.node.destroy_client(client)

    def set_parameters(self, node_name: str, values: dict[str, Any], timeout: float = 10.0) -> list[Any]:
        """``ros2 param set`` through the node's service; one SetParametersResult per value."""
        from rcl_interfaces.srv import SetParameters
        from rclpy.parameter import Parameter
        req = SetParameters.Request()
        req.parameters = [Parameter(k, value=v).to_parameter_msg() for k, v in values.items()]
        return list(self.call(SetParameters, f"{node_name}/set_parameters", req, timeout).results)

    def get_parameters(self, node_name: str, names: Sequence[str], timeout: float = 10.0) -> list[Any]:
        from rcl_interfaces.srv import GetParameters
        from rclpy.parameter import parameter_value_to_python
        req = GetParameters.Request(names=list(names))
        res = self.call(GetParameters, f"{node_name}/get_parameters", req, timeout)
        return [parameter_value_to_python(v) for v in res.values]

    def close(self) -> None:
        if not self._running:
            return
        self._running = False
        self._thread.join(5.0)
        self._executor.shutdown()
        self.node.destroy_node()
        self._rclpy.try_shutdown(context=self.context)

    def __enter__(self) -> "TopicProbe":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


# ---------------------------------------------------------------- environment
class RosEnv:
    """One test's ROS world: leased domain, environment, and the processes and
    probes started through it (all stopped/closed at teardown)."""

    def __init__(self, tmp_path: Path, monkeypatch: Any = None):
        from dar_control.nodes.runtime import DomainLease, ros_env_vars
        self.tmp_path = Path(tmp_path)
        self._lease = DomainLease()
        self.domain_id = self._lease.domain_id
        self.log_dir = self.tmp_path / "ros_logs"
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.env = ros_env_vars(self.domain_id)
        self.env["ROS_LOG_DIR"] = str(self.log_dir)
        self.env["PYTHONUNBUFFERED"] = "1"
        if monkeypatch is not None:
            for key in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE", "AMENT_PREFIX_PATH"):
                monkeypatch.setenv(key, self.env[key])
            monkeypatch.delenv("ROS_LOCALHOST_ONLY", raising=False)
        self._procs: list[NodeProcess] = []
        self._probes: list[TopicProbe] = []
        self._contexts: list[Any] = []

    def start(self, argv: Sequence[str], name: str | None = None,
              extra_env: dict[str, str] | None = None) -> NodeProcess:
        name = name or Path(str(argv[-1] if len(argv) > 1 else argv[0])).name
        env = {**self.env, **(extra_env or {})}
        p = NodeProcess(argv, env, self.tmp_path / f"{name}-{len(self._procs)}.log")
        self._procs.append(p)
        return p

    def start_module(self, module: str, *args: str, **kw: Any) -> NodeProcess:
        return self.start(NodeProcess.module_argv(module, *args), name=kw.pop("name", module), **kw)

    def start_script(self, script: str, *args: str, **kw: Any) -> NodeProcess:
        return self.start(NodeProcess.script_argv(script, *args), name=kw.pop("name", script), **kw)

    def probe(self, name: str = "dar_test_probe") -> TopicProbe:
        p = TopicProbe(self.domain_id, name)
        self._probes.append(p)
        return p

    def context(self) -> Any:
        """An initialised rclpy Context on this domain for in-process nodes."""
        import rclpy
        from rclpy.signals import SignalHandlerOptions
        ctx = rclpy.Context()
        rclpy.init(context=ctx, domain_id=self.domain_id, signal_handler_options=SignalHandlerOptions.NO)
        self._contexts.append(ctx)
        return ctx

    def close(self) -> None:
        for p in self._procs:
            if p.alive():
                p.stop(sigint_timeout=5.0)
        for pr in self._probes:
            pr.close()
        if self._contexts:
            import rclpy
            for ctx in self._contexts:
                rclpy.try_shutdown(context=ctx)
        self._lease.release()


def plant_freeze_s(bag: Any) -> float:
    """Longest gap between the plant's joint-state stamps in a recorded run [s].
    A realtime loop frozen that long (the VM, or a process stalled: seen here
    at 334-337 ms, plant and controller together, at the moment the recorder's
    readers matched late) loses the arms whatever the controller does."""
    import numpy as np

    from dar_control.recording.bag import read_topic_arrays
    stamps = read_topic_arrays(bag, ["/dar/joint_states"])["/dar/joint_states"].stamp
    return float(np.diff(np.unique(stamps)).max() * 1e-9) if len(stamps) > 1 else 0.0
