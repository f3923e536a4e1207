"""Hand-computed checks of the paper's reward functions (eqs 1-9) at their breakpoints."""

import math

import pytest

from curla_trainer.episode import Termination
from curla_trainer.errors import ConfigError
from curla_trainer.rewards import (
    AboveMax,
    CollisionMode,
    HighForm,
    RewardConfig,
    RewardInputError,
    RewardKind,
    SpeedForm,
    StepReward,
    TerminalPenalty,
    angle_reward,
    centering_reward,
    collision_penalty,
    reward_curla,
    reward_sca,
    speed_reward_curla,
    speed_reward_sca,
)

pytestmark = pytest.mark.unit

PRINTED = RewardConfig(speed_form=SpeedForm.PRINTED)
EXTEND = RewardConfig(above_max=AboveMax.EXTEND)
CODE = RewardConfig(high_form=HighForm.CODE)
CODE_EXTEND = RewardConfig(high_form=HighForm.CODE, above_max=AboveMax.EXTEND)

# (v km/h, eq 7, eq 8 figure, eq 8 printed); 120 km/h is past v_max: clamped to 0.
SPEED_TABLE = [
    (0.0, 0.0, 0.0, 0.0),
    (7.5, 0.5, 0.25, 0.25),
    (15.0, 1.0, 0.5, 0.0),
    (37.5, 1.0, 0.75, 0.5),
    (60.0, 1.0, 1.0, 1.0),
    (82.5, 0.5, 0.5, 0.5),
    (105.0, 0.0, 0.0, 0.0),
    (120.0, 0.0, 0.0, 0.0),
]


@pytest.mark.parametrize(('v', 'sca', 'figure', 'printed'), SPEED_TABLE)
def test_speed_rewards_at_breakpoints(v, sca, figure, printed):
    assert speed_reward_sca(v) == pytest.approx(sca, abs=1e-12)
    assert speed_reward_curla(v) == pytest.approx(figure, abs=1e-12)
    assert speed_reward_curla(v, PRINTED) == pytest.approx(printed, abs=1e-12)


def test_printed_eq8_jumps_at_v_min_figure_does_not():
    below, above = 15.0 - 1e-9, 15.0 + 1e-9
    assert speed_reward_curla(below, PRINTED) == pytest.approx(0.5)
    assert speed_reward_curla(above, PRINTED) == pytest.approx(0.0, abs=1e-9)
    assert speed_reward_curla(below) == pytest.approx(0.5)
    assert speed_reward_curla(above) == pytest.approx(0.5)


def test_extend_keeps_the_paper_line_falling_past_v_max():
    # (105 - 120) / (105 - 60) = -1/3 for both eq 7 and eq 8 (paper form) above the target.
    assert speed_reward_sca(120.0, EXTEND) == pytest.approx(-1.0 / 3.0)
    assert speed_reward_curla(120.0, EXTEND) == pytest.approx(-1.0 / 3.0)
    assert speed_reward_curla(82.5, EXTEND) == pytest.approx(0.5)
    assert speed_reward_sca(150.0, EXTEND) == pytest.approx(-1.0)


# (v km/h, eq 8 code form with above_max extend = the authors' code, with clamp)
CODE_TABLE = [
    (37.5, 0.75, 0.75),  # below v_target the code form changes nothing (figure: 0.75)
    (60.0, 1.0, 1.0),
    (82.5, 0.75, 0.75),  # 1 - 0.5 * 22.5 / 45
    (105.0, 0.5, 0.5),
    (106.0, 0.3, 0.3),  # 0.5 - 0.2 * 1
    (110.0, -0.5, 0.0),  # 0.5 - 0.2 * 5 = -0.5; clamp floors it at 0
]


@pytest.mark.parametrize(('v', 'code', 'clamped'), CODE_TABLE)
def test_code_high_form_of_eq8(v, code, clamped):
    assert speed_reward_curla(v, CODE_EXTEND) == pytest.approx(code, abs=1e-12)
    assert speed_reward_curla(v, CODE) == pytest.approx(clamped, abs=1e-12)


def test_default_high_form_is_the_papers():
    assert RewardConfig().high_form is HighForm.PAPER
    assert speed_reward_curla(82.5) == pytest.approx(0.5, abs=1e-12)
    assert speed_reward_curla(105.0) == pytest.approx(0.0, abs=1e-12)
    assert speed_reward_curla(110.0) == 0.0


def test_code_high_form_leaves_eq7_and_printed_rise_alone():
    assert speed_reward_sca(82.5, CODE_EXTEND) == pytest.approx(0.5, abs=1e-12)
    assert speed_reward_sca(110.0, CODE_EXTEND) == pytest.approx(-5.0 / 45.0, abs=1e-12)
    printed_code = RewardConfig(speed_form='printed', high_form='code')
    assert speed_reward_curla(37.5, printed_code) == pytest.approx(0.5, abs=1e-12)
    assert speed_reward_curla(82.5, printed_code) == pytest.approx(0.75, abs=1e-12)
    assert speed_reward_curla(math.inf, CODE) == 0.0
    assert speed_reward_curla(math.inf, CODE_EXTEND) == -math.inf


def test_code_high_form_in_the_combined_reward():
    # r_alpha 0.5 (10 deg) * r_d 0.5 (1.5 m) * r_v' 0.75 (82.5 km/h, code) + r_c 0
    assert reward_curla(math.radians(10.0), 1.5, 82.5, 0.0, config=CODE) == pytest.approx(
        0.1875)


def test_negative_speed_counts_as_standstill():
    assert speed_reward_sca(-10.0) == 0.0
    assert speed_reward_curla(-10.0) == 0.0


@pytest.mark.parametrize(('deg', 'expected'), [(0, 1.0), (10, 0.5), (20, 0.0), (30, 0.0)])
def test_angle_reward(deg, expected):
    assert angle_reward(math.radians(deg)) == pytest.approx(expected, abs=1e-12)
    assert angle_reward(-math.radians(deg)) == pytest.approx(expected, abs=1e-12)


@pytest.mark.parametrize(('d', 'expected'), [(0.0, 1.0), (1.5, 0.5), (3.0, 0.0), (4.5, 0.0)])
def test_centering_reward(d, expected):
    assert centering_reward(d) == pytest.approx(expected, abs=1e-12)
    assert centering_reward(-d) == pytest.approx(expected, abs=1e-12)


@pytest.mark.parametrize(
    ('intensity', 'expected'),
    [(0.0, 0.0), (1.0, 0.0), (10.0, -1.0), (1e4, -1.0), (math.sqrt(10.0), -0.5), (-3.0, 0.0)],
)
def test_collision_penalty(intensity, expected):
    assert collision_penalty(intensity) == pytest.approx(expected, abs=1e-12)


def test_combined_rewards():
    alpha = math.radians(10.0)  # r_alpha 0.5
    # SCA: 0.5 * 0.5 (d 1.5) * 1 (37.5 km/h) = 0.25
    assert reward_sca(alpha, 1.5, 37.5) == pytest.approx(0.25)
    # revised: 0.5 * 0.5 * 0.75 + r_c(sqrt(10)) = 0.1875 - 0.5
    assert reward_curla(alpha, 1.5, 37.5, math.sqrt(10.0)) == pytest.approx(-0.3125)
    assert reward_curla(alpha, 1.5, 37.5, 1e4, penalty=False) == pytest.approx(0.1875)
    assert reward_curla(0.0, 0.0, 60.0, 0.0) == pytest.approx(1.0)
    # eq 2 range [-1, 1]: worst case is 0 shaped and -1 penalty
    assert reward_curla(math.radians(30), 0.0, 60.0, 1e4) == pytest.approx(-1.0)


def test_infinities_give_no_nan():
    inf = math.inf
    values = [
        angle_reward(inf), centering_reward(-inf), speed_reward_sca(inf),
        speed_reward_curla(inf), collision_penalty(inf), reward_curla(inf, inf, inf, inf),
    ]
    assert values == [0.0, 0.0, 0.0, 0.0, -1.0, -1.0]


def test_nan_input_raises_with_the_name():
    with pytest.raises(RewardInputError, match='v_kmh'):
        speed_reward_curla(math.nan)
    with pytest.raises(RewardInputError, match='intensity'):
        reward_curla(0.0, 0.0, 30.0, math.nan, penalty=False)


def test_step_reward_terminal_modes():
    fail, laps, cap = Termination.OFF_LANE, Termination.LAPS_DONE, Termination.STEP_CAP
    default = StepReward(RewardKind.REVISED, penalty=True)
    assert default(0.0, 0.0, 60.0, 0.0, terminal=fail) == -10.0
    assert default(0.0, 0.0, 60.0, 0.0, terminal=laps) == pytest.approx(1.0)
    assert default(0.0, 0.0, 60.0, 0.0, terminal=cap) == pytest.approx(1.0)
    ref = StepReward('sca', penalty=False, config=RewardConfig(terminal=TerminalPenalty.ALL))
    assert ref(0.0, 0.0, 60.0, 0.0, terminal=laps) == -10.0
    assert ref(0.0, 0.0, 60.0, 0.0, terminal=Termination.ABORTED) == pytest.approx(1.0)
    none = StepReward('revised', True, RewardConfig(terminal='none', terminal_reward=-3.0))
    assert none(0.0, 0.0, 60.0, 0.0, terminal=Termination.STOPPED) == pytest.approx(1.0)


def test_step_reward_collision_modes():
    per_step = StepReward('revised', penalty=True)
    assert [per_step(0.0, 0.0, 60.0, i) for i in (10.0, 0.0)] == pytest.approx([0.0, 1.0])
    sticky = StepReward('revised', True, RewardConfig(collision_mode=CollisionMode.STICKY))
    # 10 -> r_c -1 sticks through the 0 steps; a new sqrt(10) replaces it; reset forgets.
    got = [sticky(0.0, 0.0, 60.0, i) for i in (10.0, 0.0, 0.0, math.sqrt(10.0), 0.0)]
    assert got == pytest.approx([0.0, 0.0, 0.0, 0.5, 0.5])
    sticky.reset()
    assert sticky(0.0, 0.0, 60.0, 0.0) == pytest.approx(1.0)


def test_sca_kind_never_penalises_collisions():
    sca = StepReward('sca', penalty=True)
    assert sca(0.0, 0.0, 37.5, 1e4) == pytest.approx(1.0)


def test_config_validation_and_round_trip():
    with pytest.raises(ConfigError, match='v_min_kmh < v_target_kmh'):
        RewardConfig(v_target_kmh=10.0)
    with pytest.raises(ConfigError, match="'figure', 'printed'"):
        RewardConfig(speed_form='curvy')
    cfg = RewardConfig(speed_form='printed', collision_mode='sticky', terminal_reward=-5.0)
    data = cfg.to_dict()
    assert data['speed_form'] == 'printed'
    assert RewardConfig.from_dict(data) == cfg
    with pytest.raises(ConfigError, match='unknown keys'):
        RewardConfig.from_dict({'v_mni_kmh': 1.0})
    assert RewardConfig().alpha_max_rad == pytest.approx(math.pi / 9)


def test_high_form_and_above_max_round_trip_and_old_dicts_load():
    cfg = RewardConfig(high_form='code', above_max='extend')
    data = cfg.to_dict()
    assert (data['high_form'], data['above_max']) == ('code', 'extend')
    assert RewardConfig.from_dict(data) == cfg
    with pytest.raises(ConfigError, match="'paper', 'code'"):
        RewardConfig(high_form='vergara')
    # A dict written before high_form existed, with above_max's old name 'reference'.
    old = RewardConfig.from_dict({'speed_form': 'figure', 'above_max': 'reference'})
    assert old.above_max is AboveMax.EXTEND
    assert old.high_form is HighForm.PAPER
    assert speed_reward_curla(120.0, old) == pytest.approx(-1.0 / 3.0)
    assert old.to_dict()['above_max'] == 'extend'
