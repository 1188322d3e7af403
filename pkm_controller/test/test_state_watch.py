"""The controller's watch of joint_states: a gap warns once the plant steps, not at its start-up."""

from pkm_controller.state_watch import StateWatch


def test_a_slow_first_step_is_the_start_up_not_a_missing_stream():
    w = StateWatch(timeout=1.0, grace=30.0)
    assert w.state(0, 10.0) == "joint_states received at step 0"
    assert w.state(0, 10.2) is None                       # step 0 re-published while the loop closes
    assert w.missing(14.0) is None                        # 3.8 s: the plant's first integration loads
    assert w.state(1, 14.9) == "joint_states at step 1 after 4.7 s of the plant's start-up"
    assert w.missing(15.5) is None


def test_a_gap_once_the_plant_steps_warns_after_the_timeout_and_the_return_is_said():
    w = StateWatch(timeout=1.0, grace=30.0)
    w.state(0, 0.0)
    w.state(1, 0.001)
    assert w.missing(0.9) is None
    assert abs(w.missing(1.6) - 1.599) < 1e-12
    assert w.state(2, 3.0) == "joint_states back at step 2 after 3.0 s"


def test_a_plant_that_never_steps_after_its_first_state_is_warned_about_after_the_grace():
    w = StateWatch(timeout=1.0, grace=30.0)
    w.state(0, 0.0)
    assert w.missing(29.0) is None and w.missing(31.0) == 31.0
    assert StateWatch(timeout=1.0).missing(100.0) is None      # no state yet: nothing to miss
