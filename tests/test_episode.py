"""Episode rules: termination cases, the low-speed timer and the per-episode record."""

import pytest

from curla_trainer.episode import (
    EpisodeError,
    EpisodeRules,
    EpisodeTracker,
    StepStatus,
    Termination,
)
from curla_trainer.errors import ConfigError

pytestmark = pytest.mark.unit

META = dict(episode=7, train_episode=5, agent='curla', stage=1, evaluation=False, seed=3,
            traffic=0, start_s=50.0)


def feed(tracker, statuses):
    outcomes = [tracker.step(s) for s in statuses]
    return outcomes


def test_three_laps_end_it():
    tr = EpisodeTracker()
    out = feed(tr, [StepStatus(0.0, 36.0, 0.0, 0.0), StepStatus(1.0, 36.0, 0.0, 2.999),
                    StepStatus(2.0, 36.0, 0.0, 3.0)])
    assert [o.done for o in out] == [False, False, True]
    assert out[-1].reason is Termination.LAPS_DONE and out[-1].step == 2


def test_off_lane_is_strictly_more_than_3_m():
    tr = EpisodeTracker()
    out = feed(tr, [StepStatus(0.0, 36.0, 3.0, 0.0), StepStatus(0.1, 36.0, -3.01, 0.0)])
    assert out[0].reason is None
    assert out[1].reason is Termination.OFF_LANE


def test_low_speed_timer_from_standstill_start():
    # Timer starts at t = 0 (no grace): stopped exactly 5 s after the start.
    tr = EpisodeTracker()
    out = feed(tr, [StepStatus(t * 0.5, 0.0, 0.0, 0.0) for t in range(11)])
    assert [o.done for o in out] == [False] * 10 + [True]
    assert out[-1].reason is Termination.STOPPED
    assert tr.time_s == pytest.approx(5.0)


def test_low_speed_timer_resets_when_speed_recovers():
    tr = EpisodeTracker()
    speeds = [0.5] * 9 + [2.0] + [0.5] * 10 + [0.5]  # 1 km/h is the threshold
    out = feed(tr, [StepStatus(i * 0.5, v, 0.0, 0.0) for i, v in enumerate(speeds)])
    # Slow 0..4 s (9 states), fast at 4.5 s, slow again from 5.0 s: ends at 10.0 s.
    assert [o.step for o in out if o.done] == [20]
    assert out[-1].reason is Termination.STOPPED
    assert tr.low_speed_time_s == pytest.approx(5.0)


def test_start_grace_delays_the_timer():
    tr = EpisodeTracker(EpisodeRules(start_grace_s=2.0))
    out = feed(tr, [StepStatus(i * 1.0, 0.0, 0.0, 0.0) for i in range(8)])
    # Timer starts at t = 2 s, ends at t = 7 s.
    assert [o.done for o in out] == [False] * 7 + [True]


def test_collisions_do_not_end_it_and_are_counted_as_events():
    tr = EpisodeTracker()
    intens = [0.0, 5.0, 8.0, 0.0, 1e4, 0.0, 0.0, 2.0]  # events at 1, 4, 7
    out = feed(tr, [StepStatus(i * 0.1, 36.0, 0.0, 0.0, c) for i, c in enumerate(intens)])
    assert not any(o.done for o in out)
    assert tr.collisions == 3


def test_end_on_collision_ends_a_training_episode_at_its_first_contact_only():
    rules = EpisodeRules(end_on_collision=True, collision_threshold=1.0)
    intens = [0.0, 0.5, 3.0, 4.0]  # 0.5 is below the threshold: the event is at state 2
    statuses = [StepStatus(i * 0.1, 36.0, 0.0, 0.0, c) for i, c in enumerate(intens)]
    tr = EpisodeTracker(rules)
    out = feed(tr, statuses[:3])
    assert [o.done for o in out] == [False, False, True]
    assert out[-1].reason is Termination.COLLISION and tr.collisions == 1
    assert Termination.COLLISION.is_failure and not Termination.COLLISION.bootstraps
    # an evaluation episode drives on through the contact
    tr.reset(training=False)
    assert not any(o.done for o in feed(tr, statuses)) and tr.collisions == 1
    # a contact at the start that goes on is one event: it ends the episode at state 0
    tr.reset()
    assert tr.step(StepStatus(0.0, 36.0, 0.0, 0.0, 2.0)).reason is Termination.COLLISION


def test_priority_laps_over_off_lane_over_stopped():
    tr = EpisodeTracker()
    assert tr.check(StepStatus(0.0, 0.0, 5.0, 3.0)) is Termination.LAPS_DONE
    assert tr.check(StepStatus(0.0, 0.0, 5.0, 0.0)) is Termination.OFF_LANE


def test_step_cap_and_abort():
    tr = EpisodeTracker(EpisodeRules(max_steps=2))
    out = feed(tr, [StepStatus(i * 0.1, 36.0, 0.0, 0.0) for i in range(3)])
    assert out[-1].reason is Termination.STEP_CAP and tr.steps == 2
    tr.reset()
    tr.step(StepStatus(0.0, 36.0, 0.0, 0.0))
    tr.abort()
    assert tr.reason is Termination.ABORTED
    with pytest.raises(EpisodeError, match='already ended'):
        tr.step(StepStatus(0.1, 36.0, 0.0, 0.0))


def test_check_changes_nothing():
    tr = EpisodeTracker()
    tr.step(StepStatus(0.0, 0.0, 0.0, 0.0))
    assert tr.check(StepStatus(5.0, 0.0, 0.0, 0.0)) is Termination.STOPPED
    assert not tr.done and tr.steps == 0
    assert tr.step(StepStatus(1.0, 36.0, 0.0, 0.0)).reason is None


def test_record_hand_computed():
    tr = EpisodeTracker()
    # 0 -> 36 km/h (10 m/s) over 1 s: trapezoid 5 m; 1 s at 10 m/s: 10 m; total 15 m in 2 s.
    feed(tr, [
        StepStatus(0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
        StepStatus(1.0, 36.0, 0.0, 0.001, 3.0, 0.5),
        StepStatus(2.0, 36.0, 4.0, 0.01, 0.0, -10.0),
    ])
    rec = tr.record(**META, wall_time_s=12.5)
    assert rec.distance_m == pytest.approx(15.0)
    assert rec.time_s == pytest.approx(2.0)
    assert rec.avg_speed_kmh == pytest.approx(27.0)  # 15 m / 2 s = 7.5 m/s
    assert rec.collisions == 1
    assert rec.collisions_per_km == pytest.approx(1 / 0.015)
    assert rec.episode_return == pytest.approx(-9.5)
    assert rec.steps == 2 and rec.laps == pytest.approx(0.01)
    assert rec.termination is Termination.OFF_LANE
    assert (rec.episode, rec.train_episode, rec.seed, rec.start_s) == (7, 5, 3, 50.0)
    assert rec.as_row()['termination'] == 'off_lane'


def test_record_of_zero_length_episode_is_finite():
    tr = EpisodeTracker()
    tr.step(StepStatus(0.0, 0.0, 9.0, 0.0, 20.0))
    rec = tr.record(**META)
    assert (rec.avg_speed_kmh, rec.collisions, rec.collisions_per_km) == (0.0, 1, 1000.0)


def test_errors():
    tr = EpisodeTracker()
    tr.step(StepStatus(1.0, 0.0, 0.0, 0.0))
    with pytest.raises(EpisodeError, match='monotonic'):
        tr.step(StepStatus(0.5, 0.0, 0.0, 0.0))
    with pytest.raises(EpisodeError, match='before the episode ended'):
        tr.record(**META)
    with pytest.raises(ConfigError, match='low_speed_time_s'):
        EpisodeRules(low_speed_time_s=0.0)


def test_a_record_does_not_depend_on_when_the_sim_started_it():
    """The same states at a later sim time give the same record, to the last bit.

    A resumed run's world starts its clock at 0 where the uninterrupted one was hours in;
    with times taken as absolute floats, time_s and distance_m differed in the last bits.
    """
    from curla_trainer.episode import step_status

    speeds = [0.0, 7.3, 19.1, 33.7, 41.9, 0.5, 0.2, 0.1] + [0.0] * 110
    records = []
    for start_ns in (0, 3_623_450_000_000, 864_000_050_000_000):  # 0, 1 h, 10 days
        tr = EpisodeTracker(EpisodeRules(low_speed_time_s=5.0))
        for k, v in enumerate(speeds):
            status = {'speed_kmh': v, 'd': 0.0, 'laps': 0.0001 * k,
                      'collision_intensity': 0.0}
            if tr.step(step_status(status, start_ns + 50_000_000 * k, 0.1)).done:
                break
        records.append(tr.record(**META))
    assert records[0].termination is Termination.STOPPED
    assert records[1] == records[0] and records[2] == records[0]
