# SPDX-License-Identifier: Apache-2.0
"""The iteration callback, stopping a run, Ctrl-C, and the GIL released during a run."""
import os
import signal
import threading
import time

import numpy as np
import pytest

import mlid
from conftest import source_path

CASE = source_path("examples", "hfb320", "estimate.toml")


@pytest.fixture(scope="module")
def case():
    return mlid.load_case(CASE)


def test_callback_sees_every_iteration(case):
    seen = []
    result = case.estimate(callback=lambda r: seen.append((r.iteration, r.cost)))
    assert result.converged
    # The start point and every iteration, as the result's log has them.
    assert [i for i, _ in seen] == list(range(result.iterations + 1))
    assert [c for _, c in seen] == [r.cost for r in result.log]
    assert seen[-1][1] == result.final_cost
    assert "iter" in mlid.format_iteration(result.log[0], header=True)


def test_returning_false_stops_the_run(case):
    full = case.estimate()
    calls = []

    def stop_after_two(r):
        calls.append(r.iteration)
        return r.iteration < 2

    result = case.estimate(callback=stop_after_two)
    assert full.iterations > 2
    assert result.termination == "stopped by the callback", result.termination
    assert not result.converged
    assert calls == [0, 1, 2]
    assert result.iterations == 2


def test_an_exception_in_the_callback_stops_and_is_raised(case):
    def fail(r):
        if r.iteration == 1:
            raise RuntimeError("from the callback")

    with pytest.raises(RuntimeError, match="from the callback"):
        case.estimate(callback=fail)


def test_ctrl_c_in_the_callback_raises_keyboard_interrupt(case):
    calls = []

    def interrupt(r):
        calls.append(r.iteration)
        if r.iteration == 1:
            os.kill(os.getpid(), signal.SIGINT)

    with pytest.raises(KeyboardInterrupt):
        case.estimate(callback=interrupt)
    assert calls == [0, 1]  # stopped at once, not after the run


PITCH = """
[parameters]
Mq = -1.0
Mde = -2.0
[states]
q = { initial = 0.0, free = false, unit = "rad/s" }
[inputs]
de = { channel = "de", unit = "rad" }
[dynamics]
q = "Mq * q + Mde * de"
[outputs]
q = "q"
"""


@pytest.fixture(scope="module")
def long_case(tmp_path_factory):
    """A one-state model on 200 000 samples: some 50 ms per iteration, long enough for a
    thread to act during a run."""
    folder = tmp_path_factory.mktemp("long")
    n = 200_000
    t = np.arange(n) * 0.01
    de = 0.05 * np.sign(np.sin(t))
    q = np.zeros(n)
    for k in range(1, n):
        q[k] = q[k - 1] + 0.01 * (-q[k - 1] - 2.0 * de[k - 1])
    q += np.random.default_rng(1).normal(0.0, 1e-3, n)
    np.savetxt(folder / "long.csv", np.column_stack([t, de, q]), delimiter=",",
               header="time [s],de [rad],q [rad/s]", comments="")
    text = """
[case]
name = "long"
[parameters]
Mq = -3.0
Mde = -0.5
[options]
noise = "estimated-diagonal"
[[records]]
file = "long.csv"
"""
    return mlid.Case.from_text(text, base_directory=str(folder), model=PITCH)


def test_ctrl_c_from_another_thread_stops_the_run(long_case):
    # The thread sends SIGINT while the C++ run goes on without the GIL; the run stops at
    # its next iteration, where mlid checks for signals before calling back.
    started = threading.Event()
    sent = []

    def send():
        started.wait(30)
        os.kill(os.getpid(), signal.SIGINT)
        sent.append(time.perf_counter())

    calls = []

    def first(r):
        calls.append(r.iteration)
        if r.iteration == 0:
            started.set()  # returns at once: the signal arrives while C++ runs

    sender = threading.Thread(target=send)
    sender.start()
    try:
        with pytest.raises(KeyboardInterrupt):
            long_case.estimate(callback=first)
    finally:
        sender.join()
    assert sent
    # Stopped at iteration 1 (the user's callback is not called once the signal is seen).
    assert calls == [0], calls
    # The case is unchanged and runs again to the end.
    again = long_case.estimate()
    assert again.converged
    assert again["Mq"].value == pytest.approx(-1.0, abs=0.01)


def test_the_gil_is_released_during_a_run(long_case):
    # A Python thread counts while the estimate runs; were the GIL held by the run, it
    # could count only while the callbacks run.
    count = [0]
    done = threading.Event()

    def counter():
        while not done.is_set():
            count[0] += 1

    counts = []
    worker = threading.Thread(target=counter)
    worker.start()
    try:
        long_case.estimate(callback=lambda r: counts.append(count[0]))
    finally:
        done.set()
        worker.join()
    steps = [b - a for a, b in zip(counts, counts[1:])]
    assert len(steps) >= 3
    assert all(s > 0 for s in steps), steps
