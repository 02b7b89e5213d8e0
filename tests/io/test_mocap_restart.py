"""The mocap receiver against garbage that imitates a publisher restart, and what a lockstep
companion waits on (``seen_frame``): no hostile pose re-anchors the genuine stream or holds the
wait for a frame that never comes."""

from __future__ import annotations

from dsam_companion.config.mocap import load_mocap
from dsam_companion.io.mocap import MocapReceiver, encode_pose

PARAMS = load_mocap("default")


def _genuine(frame: int) -> bytes:
    return encode_pose(0.01 * frame, frame, [0.0, 0.0, 1.0], [1.0, 0.0, 0.0, 0.0])


def test_garbage_numbered_far_behind_never_restarts_the_genuine_stream():
    """Poses numbered 0 (or any far-behind number), stamped like the genuine stream, one or two
    in a row between genuine poses: held as restart candidates, never a re-anchor; the newest
    frame number never goes back and every genuine pose is taken."""
    rx = MocapReceiver(PARAMS)
    gap = PARAMS.stream.restart_gap_frames
    base = gap + 100
    for k in range(base, base + 100):
        t_arr = 0.01 * k
        assert rx.handle_payload(_genuine(k), t_arrival_s=t_arr)
        for j in range(k % 3):  # 0, 1 or 2 garbage poses, numbered upwards from 0 like a stream
            rx.handle_payload(
                encode_pose(0.01 * k + 0.001 * j, j, [0.0, 0.0, 1.0], [1.0, 0.0, 0.0, 0.0]),
                t_arrival_s=t_arr + 0.001 * (j + 1),
            )
            assert rx.newest_frame_number == k
    assert rx.counters.restarts == 0 and rx.counters.accepted == 100
    assert rx.counters.restart_candidates == sum(k % 3 for k in range(base, base + 100))


def test_seen_frame_is_true_once_the_frame_came_and_no_garbage_holds_it():
    rx = MocapReceiver(PARAMS)
    gap = PARAMS.stream.restart_gap_frames
    for k in range(gap + 10, gap + 20):
        rx.handle_payload(_genuine(k), t_arrival_s=0.01 * k)
    n = gap + 20
    assert rx.seen_frame(n - 1) and not rx.seen_frame(n)
    # garbage before the announced frame: numbered 0, in the future, malformed
    rx.handle_payload(
        encode_pose(0.01 * (n - 1), 0, [0.0, 0.0, 1.0], [1.0, 0.0, 0.0, 0.0]), t_arrival_s=0.01 * n
    )
    rx.handle_payload(_genuine(n - 1)[:40], t_arrival_s=0.01 * n)
    assert not rx.seen_frame(n)
    # the announced frame comes, even one whose capture time does not fit (then dropped): seen
    rx.handle_payload(encode_pose(0.0, n, [0.0, 0.0, 1.0], [1.0, 0.0, 0.0, 0.0]), t_arrival_s=0.01 * n)
    assert rx.seen_frame(n) and rx.counters.inconsistent == 1
    # a frame lost on the way: the stream past it counts as seen
    rx.handle_payload(_genuine(n + 2), t_arrival_s=0.01 * (n + 2))
    assert rx.seen_frame(n + 1) and rx.seen_frame(n + 2) and not rx.seen_frame(n + 3)
