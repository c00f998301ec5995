"""The internal steps of a host's communication step (`cosim.stepwise.internal_steps`): on the grid
t0 + k h, ending exactly at the host's point."""
import pytest

from flexarm.orchestration.cosim.stepwise import _as_bytes, _as_floats, internal_steps

H = 1e-4


def test_on_the_grid_the_steps_are_the_masters():
    """From a grid point to another: steps of exactly h from t0 + k h, as `master.simulate` calls them."""
    steps = internal_steps(0.0, H, 3 * H, 3 * H + 1e-3)
    assert [(t, h) for t, h, _ in steps] == [((3 + k) * H, H) for k in range(10)]
    assert steps[-1][2] == 13 * H                      # the grid point itself, not 3 h + 1e-3


def test_an_off_grid_point_ends_with_a_shorter_step_and_the_next_returns_to_the_grid():
    first = internal_steps(0.0, H, 0.0, 1.5 * H)
    assert [(t, t_next) for t, _, t_next in first] == [(0.0, H), (H, 1.5 * H)]
    assert first[1][1] == pytest.approx(0.5 * H, rel=1e-12)
    second = internal_steps(0.0, H, 1.5 * H, 3 * H)
    assert [t_next for *_, t_next in second] == [2 * H, 3 * H] and second[1][1] == H
    assert second[0][1] == pytest.approx(0.5 * H, rel=1e-12)


def test_a_step_shorter_than_h_and_a_point_within_rounding_of_the_grid():
    assert internal_steps(0.0, H, 0.0, 0.25 * H) == [(0.0, 0.25 * H, 0.25 * H)]
    assert internal_steps(0.0, H, 0.0, H * (1 + 1e-13)) == [(0.0, H, H)]   # that is the grid point
    steps = internal_steps(0.0, H, H * (1 - 1e-13), 3 * H)                 # no step of 1e-17 s first
    assert len(steps) == 2 and steps[-1] == (2 * H, H, 3 * H)


def test_a_serialized_state_keeps_every_byte():
    for data in (b"", b"\x00", bytes(range(256)) * 3 + b"\xff\xf8"):
        assert _as_bytes(_as_floats(data)) == data
