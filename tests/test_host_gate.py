"""The host gate between timing and compute, with two gates on one lock file standing for two
worker processes (flock locks belong to open files, so two opens conflict like two processes)."""

import fcntl
import os
import threading
import time

from swiftdiff.host_gate import host_gate


def timer_is_waiting(folder) -> bool:
    """Whether some timer holds the intent lock (it does from its request on)."""
    with (folder / "locks" / "timing.lock.intent").open("a") as intent:
        try:
            fcntl.flock(intent, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except BlockingIOError:
            return True
        fcntl.flock(intent, fcntl.LOCK_UN)
        return False


def in_thread(action) -> threading.Event:
    done = threading.Event()
    threading.Thread(target=lambda: (action(), done.set()), daemon=True).start()
    return done


def hold(context, seconds: float):
    def action():
        with context:
            time.sleep(seconds)

    return action


def test_compute_waits_while_another_worker_times(tmp_path):
    timer, worker = host_gate(tmp_path), host_gate(tmp_path)
    with timer.timing():
        computed = in_thread(hold(worker.computing(), 0))
        time.sleep(0.3)
        assert not computed.is_set()
    assert computed.wait(10)
    with worker.computing():  # and goes straight through when nobody times
        pass


def test_timing_waits_for_running_compute_to_finish(tmp_path):
    timer, worker = host_gate(tmp_path), host_gate(tmp_path)
    with worker.computing():
        timed = in_thread(hold(timer.timing(), 0))
        time.sleep(0.3)
        assert not timed.is_set()
    assert timed.wait(10)


def test_a_waiting_timer_is_not_starved_by_workers_computing_in_turn(tmp_path):
    """Worker A computes; a timer asks; worker B asks to compute after it: B waits for the timing."""
    timer, worker_a, worker_b = host_gate(tmp_path), host_gate(tmp_path), host_gate(tmp_path)
    order = []

    def timing():
        with timer.timing():
            order.append("timing")
            time.sleep(0.3)
            order.append("timing done")

    def compute_b():
        with worker_b.computing():
            order.append("b computes")

    with worker_a.computing():
        timed = in_thread(timing)
        deadline = time.monotonic() + 10
        while not timer_is_waiting(tmp_path) and time.monotonic() < deadline:
            time.sleep(0.01)
        computed_b = in_thread(compute_b)
        time.sleep(0.3)
        assert not timed.is_set() and not computed_b.is_set()
    assert timed.wait(10) and computed_b.wait(10)
    assert order == ["timing", "timing done", "b computes"]


def test_compute_holds_nest_within_one_worker(tmp_path):
    timer, worker = host_gate(tmp_path), host_gate(tmp_path)
    with worker.computing():
        with worker.computing():
            pass
        timed = in_thread(hold(timer.timing(), 0))
        time.sleep(0.3)
        assert not timed.is_set()  # the inner release did not open the gate
    assert timed.wait(10)


def open_lock_files(folder) -> list[str]:
    """The lock files of `folder` this process holds open."""
    links = []
    for fd in os.listdir("/proc/self/fd"):
        try:
            links.append(os.readlink(f"/proc/self/fd/{fd}"))
        except FileNotFoundError:  # the listing's own descriptor, closed by now
            continue
    return sorted(link for link in links if link.startswith(str(folder / "locks")))


def test_a_closed_gate_lets_go_of_its_lock_files(tmp_path):
    """A worker run inside a longer-lived process (the API, a test) leaves no file open behind it."""
    with host_gate(tmp_path) as gate:
        with gate.timing():
            assert timer_is_waiting(tmp_path)
        assert len(open_lock_files(tmp_path)) == 2
    assert open_lock_files(tmp_path) == []
