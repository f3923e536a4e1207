import math
import os

import pytest

from curla_sim.errors import ConfigError
from curla_sim.track import (
    MIN_RADIUS_M,
    TRACKS_DIR,
    Arc,
    LapCounter,
    Straight,
    close_loop,
    get_track,
    heading_error,
    load_track_file,
    progress_delta,
    track_names,
    wrap_angle,
)

pytestmark = pytest.mark.unit

OVAL_LENGTH = 500.0 + 2 * math.pi * 120.0  # two 250 m straights, two 120 m half circles


@pytest.fixture(scope='module')
def oval():
    return get_track('oval')


def test_registered_layouts_are_closed_loops_of_the_right_size():
    assert {'highway', 'oval', 'chicane'} <= set(track_names())
    for name in track_names():
        t = get_track(name)
        assert 1000.0 <= t.length <= 2000.0
        assert t.n_lanes >= 2 and t.lane_width == 3.5
        assert t.min_clearance() > 2 * t.half_width + 10.0  # never overlaps itself


def test_highway_has_left_and_right_curves_of_mixed_radius():
    radii = {p.radius * math.copysign(1, p.angle_deg) for p in get_track('highway').pieces
             if isinstance(p, Arc)}
    assert any(r > 0 for r in radii) and any(r < 0 for r in radii)
    assert min(abs(r) for r in radii) <= 60.0 and max(abs(r) for r in radii) >= 200.0


def test_oval_length_and_points(oval):
    assert oval.length == pytest.approx(OVAL_LENGTH, abs=1e-6)
    assert oval.point_at(100.0) == pytest.approx((100.0, 0.0))
    # End of the first straight, then a quarter of the 120 m left half circle.
    s = 250.0 + math.pi / 2 * 120.0
    assert oval.point_at(s) == pytest.approx((370.0, 120.0), abs=1e-3)
    assert oval.heading_at(s) == pytest.approx(math.pi / 2, abs=1e-6)
    assert oval.curvature_at(s) == pytest.approx(1 / 120.0)
    assert oval.point_at(s, lateral=2.0) == pytest.approx((368.0, 120.0), abs=1e-3)


def test_lane_offsets(oval):
    assert oval.lane_offset(0) == -1.75 and oval.lane_offset(1) == 1.75
    with pytest.raises(ConfigError, match='valid: 0..1'):
        oval.lane_offset(2)


def test_project_gives_arc_length_and_signed_offset(oval):
    assert oval.project(100.0, -1.75) == pytest.approx((100.0, -1.75))
    assert oval.project(100.0, 2.0) == pytest.approx((100.0, 2.0))
    # 5 m outside the first curve (right of travel in a left turn).
    s, lat = oval.project(375.0, 120.0)
    assert s == pytest.approx(250.0 + math.pi / 2 * 120.0, abs=0.01)
    assert lat == pytest.approx(-5.0, abs=1e-3)


def test_wrap_and_heading_error():
    assert wrap_angle(3 * math.pi / 2) == pytest.approx(-math.pi / 2)
    assert heading_error(0.1, 0.0) == pytest.approx(0.1)
    # Lane heading just below +pi, car just above -pi: 0.1 rad apart, not 2 pi - 0.1.
    assert heading_error(-math.pi + 0.05, math.pi - 0.05) == pytest.approx(0.1)


def test_progress_delta_across_the_start_line():
    assert progress_delta(10.0, 15.0, 1000.0) == pytest.approx(5.0)
    assert progress_delta(998.0, 3.0, 1000.0) == pytest.approx(5.0)  # forwards over the line
    assert progress_delta(3.0, 998.0, 1000.0) == pytest.approx(-5.0)  # backwards over it


def test_lap_counter_forward_reverse_and_backwards_start_line():
    lc = LapCounter(1000.0, 900.0)
    for s in range(900, 1000, 10):
        lc.update(float(s))
    for s in range(0, 1000, 10):  # one full lap plus the first 100 m
        lc.update(float(s))
    assert lc.laps == pytest.approx(1.09)
    for s in range(990, -1, -10):  # reverse the whole lap again
        lc.update(float(s % 1000))
    assert lc.laps == pytest.approx(0.09 + 0.01)
    lc2 = LapCounter(1000.0, 5.0)
    for s in (2.0, 998.0, 990.0, 998.0, 3.0, 10.0):  # back over the line and forward again
        lc2.update(s)
    assert lc2.laps == pytest.approx(0.005)


def test_close_loop_solves_two_straights_and_rejects_bad_layouts():
    # A rounded square with 100 m sides: the two free sides must come out at 100 m.
    square = [Straight(0.0), Arc(50, 90), Straight(0.0), Arc(50, 90),
              Straight(100.0), Arc(50, 90), Straight(100.0), Arc(50, 90)]
    pieces = close_loop(square, (0, 2))
    assert pieces[0].length == pytest.approx(100.0) and pieces[2].length == pytest.approx(100.0)
    with pytest.raises(ConfigError, match='360'):
        close_loop([Straight(0.0), Arc(50, 90), Straight(0.0)], (0, 2))
    with pytest.raises(ConfigError, match='parallel'):
        close_loop([Straight(0.0), Arc(50, 180), Straight(0.0), Arc(50, 180)], (0, 2))


def test_unknown_track_lists_valid_names():
    with pytest.raises(ConfigError, match='valid: highway') as err:
        get_track('monza')
    assert '.yaml track file' in str(err.value)
    with pytest.raises(ConfigError, match='unknown track'):
        get_track('righty')  # a shipped file, not a registered name


# --- track files ----------------------------------------------------------------------
def _rect(s0, s2, s4, s6, r=50):
    """A rounded rectangle: straights east, north, west, south joined by left quarter arcs."""
    arc = f'  - arc: {{radius: {r}, angle: 90}}\n'
    return ''.join(f'  - straight: {s}\n{arc}' for s in (s0, s2, s4, s6))


RECT = 'pieces:\n' + _rect(100, 60, 100, 60)
RECT_LENGTH = 2 * 100 + 2 * 60 + 4 * (math.pi / 2 * 50)  # = 320 + 100 pi = 634.16 m


def _write(tmp_path, text, name='t.yaml'):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_track_file_length_is_the_sum_of_its_pieces(tmp_path):
    t = load_track_file(_write(tmp_path, RECT))
    assert t.name == 't'  # the file's stem when the file has no name
    assert t.length == pytest.approx(RECT_LENGTH, abs=1e-6)
    assert [p.length for p in t.pieces[::2]] == [100, 60, 100, 60]
    assert t.point_at(100.0) == pytest.approx((100.0, 0.0), abs=1e-6)
    assert t.curvature_at(110.0) == pytest.approx(1 / 50)


def test_track_file_free_straights_are_solved(tmp_path):
    text = 'name: box\npieces:\n' + _rect(0, 0, 100, 60) + 'free: [0, 2]\n'
    t = get_track(str(_write(tmp_path, text)))
    assert t.name == 'box'
    # Opposite sides of the rectangle must match: 100 m east, 60 m north.
    assert t.pieces[0].length == pytest.approx(100.0) and t.pieces[2].length == pytest.approx(60)
    assert t.length == pytest.approx(RECT_LENGTH, abs=1e-6)


def test_get_track_caches_files_by_path_and_mtime(tmp_path):
    path = _write(tmp_path, RECT, 'cached.yml')
    first = get_track(path)
    assert get_track(str(path)) is first
    path.write_text('pieces:\n' + _rect(200, 60, 200, 60))
    os.utime(path, ns=(1, path.stat().st_mtime_ns + 10**9))  # a surely different mtime
    second = get_track(path)
    assert second is not first and second.length == pytest.approx(RECT_LENGTH + 200)


def test_missing_track_file(tmp_path):
    path = tmp_path / 'nowhere.yaml'
    with pytest.raises(ConfigError, match='no such track file') as err:
        get_track(str(path))
    assert str(err.value).startswith(str(path)) and 'highway' in str(err.value)


# A dent in the top side of a 100 m wide oval: down `depth` m, 20 m along, and back up.
# depth 80 ends 4 m above the bottom straight (too close), 100 crosses it.
def _dent(depth):
    return ('pieces:\n  - straight: 300\n  - arc: {radius: 50, angle: 180}\n'
            '  - straight: 100\n  - arc: {radius: 8, angle: 90}\n'
            f'  - straight: {depth}\n  - arc: {{radius: 8, angle: -90}}\n'
            '  - straight: 20\n  - arc: {radius: 8, angle: -90}\n'
            f'  - straight: {depth}\n  - arc: {{radius: 8, angle: 90}}\n'
            '  - straight: 148\n  - arc: {radius: 50, angle: 180}\n')


BAD_FILES = {
    # id: (file text, piece index at fault or None, phrases the message must contain)
    'not_yaml': ('pieces: [\n', None, ['not valid YAML', 'line 2']),
    'empty': ('', None, ['a track file is a mapping', 'found nothing']),
    'not_mapping': ('- straight: 100\n', None, ['a track file is a mapping', 'pieces']),
    'unknown_key': (RECT + 'lanes: 3\n', None, ['unknown key(s) lanes', 'name, pieces, free']),
    'pieces_missing': ('name: x\n', None, ['pieces must be a non-empty list', 'missing']),
    'pieces_empty': ('pieces: []\n', None, ['pieces must be a non-empty list', 'straight:']),
    'piece_two_kinds': (RECT + '  - {straight: 5, arc: {radius: 50, angle: 90}}\n', 8,
                        ['exactly one of', 'arc: {radius: R_M']),
    'piece_unknown_kind': ('pieces:\n  - straight: 100\n  - curve: 50\n', 1,
                           ['{curve: 50}', 'exactly one of']),
    'piece_not_mapping': ('pieces:\n  - straight: 100\n  - straight\n', 1, ['exactly one of']),
    'arc_without_angle': ('pieces:\n  - arc: {radius: 50}\n', 0, ['radius and angle']),
    'non_numeric': ('pieces:\n  - straight: 100\n  - straight: far\n', 1,
                    ['must be a number', 'far']),
    'exponent_as_text': ('pieces:\n  - straight: 1e3\n', 0, ['must be a number', '1.0e+3']),
    'non_finite': ('pieces:\n  - arc: {radius: .nan, angle: 90}\n', 0, ['must be finite']),
    'bool_value': ('pieces:\n  - straight: yes\n', 0, ['must be a number']),
    'free_not_two': (RECT + 'free: [0]\n', None, ['free must be a list of two', '[0, 2, 4, 6]']),
    'free_twice': (RECT + 'free: [2, 2]\n', None, ['names piece 2 twice']),
    'free_out_of_range': (RECT + 'free: [0, 9]\n', None, ['free index 9', '0..7']),
    'free_arc': (RECT + 'free: [0, 1]\n', 1, ['is not a straight', 'straight pieces']),
    'free_parallel': ('pieces:\n' + _rect(0, 60, 0, 60) + 'free: [0, 4]\n', None,
                      ['free pieces 0 {straight: 0} and 4 {straight: 0}', 'parallel']),
    # An extra 200 m east after the rectangle: piece 0 would have to be -100 m.
    'free_negative': ('pieces:\n' + _rect(0, 0, 100, 100) + '  - straight: 200\n'
                      'free: [0, 2]\n', None, ['free pieces 0', '-100.0 m', 'must be > 0']),
    'gap_without_free': ('pieces:\n' + _rect(120, 60, 100, 60), None,
                         ['does not close', '20.00 m', 'heading error', 'free: [i, j]']),
    'arcs_not_360': ('pieces:\n' + _rect(100, 60, 100, 60).rsplit('  - arc', 1)[0], None,
                     ['turn 270 degrees', '+360', '-360']),
    'negative_straight': ('pieces:\n' + _rect(100, 60, 100, -60), 6,
                          ['cannot be negative', '{straight: -60}']),
    'zero_straight': ('pieces:\n' + _rect(100, 0, 100, 60), 2, ['0 m', 'free']),
    'radius_too_small': ('pieces:\n  - straight: 100\n  - arc: {radius: 5, angle: 90}\n', 1,
                         ['{arc: {radius: 5, angle: 90}}', f'minimum is {MIN_RADIUS_M:g} m']),
    'zero_angle': ('pieces:\n  - straight: 100\n  - arc: {radius: 50, angle: 0}\n', 1,
                   ['0 degrees']),
    'too_close': (_dent(80), 0, ['too close', '4.0 m between', 'and 6 {straight: 20}', '>= 11 m']),
    'crossing': (_dent(100), 0, ['crosses', '>= 11 m']),
}


@pytest.mark.parametrize('case', list(BAD_FILES))
def test_bad_track_file_names_file_and_piece(tmp_path, case):
    text, piece, phrases = BAD_FILES[case]
    path = _write(tmp_path, text, f'{case}.yaml')
    with pytest.raises(ConfigError) as err:
        get_track(str(path))
    message = str(err.value)
    assert message.startswith(f'{path}: '), message
    if piece is not None:
        assert f'piece {piece} ' in message or f'pieces {piece} ' in message, message
    for phrase in phrases:
        assert phrase in message, message


def test_min_radius_is_the_full_lock_circle_plus_half_the_road():
    # wheelbase 2.8 m / tan(0.6 rad) = 4.09 m, + 3.5 m half road = 7.59 m, rounded up.
    assert MIN_RADIUS_M == 8.0
    get_track(str(TRACKS_DIR / 'righty.yaml'))  # and files are checked against it


def test_shipped_righty_turns_right_and_keeps_clear_of_itself():
    t = get_track(str(TRACKS_DIR / 'righty.yaml'))
    assert t.name == 'righty' and 1200.0 <= t.length <= 1800.0
    arcs = [p for p in t.pieces if isinstance(p, Arc)]
    assert sum(p.angle_deg for p in arcs) == pytest.approx(-360.0)  # clockwise
    assert sum(p.angle_deg < 0 for p in arcs) >= 3
    assert all(60.0 <= p.radius <= 200.0 for p in arcs)
    kappa = [t.curvature_at(s) for s in range(0, int(t.length), 5)]
    assert min(kappa) < 0.0 < max(kappa)  # right curves, and a left one
    assert t.min_clearance() > 2 * t.half_width + 10.0


def test_env_accepts_a_track_file(tmp_path):
    from curla_sim.env import CuRLALapEnv

    path = _write(tmp_path, 'name: box\npieces:\n' + _rect(0, 0, 100, 60) + 'free: [0, 2]\n')
    env = CuRLALapEnv(track=path, camera_size=(32, 16))
    try:
        obs, info = env.reset(seed=1)
        assert env.world.track.name == 'box'
        assert env.world.track.length == pytest.approx(RECT_LENGTH, abs=1e-6)
        assert obs['image'].shape == (16, 32, 3) and info['laps'] == pytest.approx(0.0)
    finally:
        env.close()
