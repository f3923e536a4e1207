"""Closed-loop highway tracks as pure geometry: centre lines, progress, offsets, laps.

A track is a chain of straights and circular arcs around a reference line, the middle of
a one-way carriageway. Lanes run in the driving direction; lane 0 is the rightmost. All
quantities are metres and radians; lateral offsets are positive to the left of travel.
Tracks are either registered layouts (`track_names()`) or YAML track files
(`load_track_file`, format in docs/tracks.md); `get_track` takes a name or a path.
"""

import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np
import yaml

from curla_sim.errors import ConfigError
from curla_sim.vehicle import VehicleConfig

LANE_WIDTH = 3.5
"""Lane width, m (a motorway lane)."""

_CAR = VehicleConfig()
_FULL_LOCK_RADIUS_M = _CAR.wheelbase / math.tan(_CAR.max_steer_angle)
MIN_RADIUS_M = float(math.ceil(_FULL_LOCK_RADIUS_M + 2 * LANE_WIDTH / 2.0))
"""Smallest arc radius of a track file, m (8 m).

The car's tightest circle is the kinematic one at full lock, wheelbase / tan(0.6 rad)
= 2.8 / 0.684 = 4.1 m; the inner road edge runs the road's half width (2 lanes * 3.5 m
/ 2 = 3.5 m) inside the reference line, so a reference radius of 4.1 + 3.5 = 7.6 m,
rounded up to 8 m, keeps even the inner lane edge drivable. It is a floor at walking
pace: at v m/s the speed-dependent lock reaches curves down to about v^2 / 8 m (35 m at
60 km/h).
"""

CLEARANCE_MARGIN_M = 4.0
"""Shoulders and grass a track file must leave between passes of its road, m."""

TRACKS_DIR = Path(__file__).with_name('tracks')
"""Folder of the shipped example track files (e.g. righty.yaml)."""


class Straight(NamedTuple):
    """A straight piece of the reference line."""

    length: float


class Arc(NamedTuple):
    """A circular arc; positive angle turns left, negative turns right."""

    radius: float
    angle_deg: float

    @property
    def length(self) -> float:
        """Arc length, m."""
        return abs(math.radians(self.angle_deg)) * self.radius


def wrap_angle(angle: float) -> float:
    """Wrap an angle to [-pi, pi)."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


def progress_delta(s_prev: float, s_new: float, length: float) -> float:
    """Signed arc-length change between two projections on a loop of `length`.

    The shorter way round wins, so crossing the start line forwards gives a small
    positive step and crossing it backwards a small negative one.
    """
    delta = (s_new - s_prev) % length
    if delta >= length / 2.0:
        delta -= length
    return delta


class LapCounter:
    """Accumulates signed progress into laps (1.0 = one lap), robust to reversing."""

    def __init__(self, length: float, s_start: float):
        self.length = float(length)
        self._s = float(s_start)
        self.distance = 0.0
        """Signed distance along the lap since the start, m."""

    def update(self, s: float) -> float:
        """Feed the newest projection; returns laps driven so far."""
        self.distance += progress_delta(self._s, s, self.length)
        self._s = float(s)
        return self.laps

    @property
    def laps(self) -> float:
        """Signed laps driven since the start."""
        return self.distance / self.length


def heading_error(direction: float, lane_heading: float) -> float:
    """Signed angle from the lane direction to the car's direction of travel, [-pi, pi)."""
    return wrap_angle(direction - lane_heading)


def _sample_reference(pieces, ds: float):
    """Sample the reference line: (xy (N, 2), heading (N,), curvature (N,), s (N,))."""
    xs, ys, hs, ks, ss = [0.0], [0.0], [0.0], [], []
    x = y = h = s = 0.0
    for piece in pieces:
        n = max(1, int(math.ceil(piece.length / ds)))
        step = piece.length / n
        if isinstance(piece, Straight):
            kappa = 0.0
        else:
            kappa = math.copysign(1.0 / piece.radius, piece.angle_deg)
        for _ in range(n):
            if kappa == 0.0:
                x += step * math.cos(h)
                y += step * math.sin(h)
            else:
                h_new = h + kappa * step
                x += (math.sin(h_new) - math.sin(h)) / kappa
                y -= (math.cos(h_new) - math.cos(h)) / kappa
                h = h_new
            s += step
            ks.append(kappa)
            xs.append(x)
            ys.append(y)
            hs.append(h)
            ss.append(s)
    # The last sample equals the first on a closed loop: drop it.
    xy = np.column_stack([xs[:-1], ys[:-1]])
    seg_heading = np.array(hs[:-1])
    s_arr = np.concatenate([[0.0], np.array(ss[:-1])])
    return xy, seg_heading, np.array(ks), s_arr, (x, y, h), s


def close_loop(pieces, free: tuple[int, int]) -> list:
    """Solve the lengths of two straights (indices `free`) so the loop closes.

    The end position is linear in straight lengths once headings are fixed, so two
    non-parallel straights give a 2x2 system. Raises ConfigError when it cannot close.
    """
    pieces = list(pieces)
    turn = sum(p.angle_deg for p in pieces if isinstance(p, Arc))
    if abs(abs(turn) - 360.0) > 1e-9:
        raise ConfigError(f'a loop must turn by +-360 degrees in total, these arcs turn {turn}')
    headings, h = [], 0.0
    for p in pieces:
        headings.append(h)
        if isinstance(p, Arc):
            h += math.radians(p.angle_deg)
    for i in free:
        pieces[i] = Straight(0.0)
    *_, end, _ = _sample_reference(pieces, 1.0)
    a = np.array([[math.cos(headings[i]) for i in free], [math.sin(headings[i]) for i in free]])
    if abs(np.linalg.det(a)) < 1e-6:
        raise ConfigError('the two free straights are parallel; pick non-parallel ones')
    lengths = np.linalg.solve(a, -np.array(end[:2]))
    if np.any(lengths <= 0.0):
        needed = ' and '.join(f'{x:.1f} m' for x in lengths)
        raise ConfigError(f'closing needs free straights {free[0]} and {free[1]} of {needed}; '
                          'both must be > 0')
    for i, length in zip(free, lengths, strict=True):
        pieces[i] = Straight(float(length))
    return pieces


@dataclass(frozen=True)
class Track:
    """A sampled closed loop with lanes; every query is a pure function of its arguments."""

    name: str
    pieces: tuple
    n_lanes: int = 2
    lane_width: float = LANE_WIDTH
    ds: float = 0.5

    def __post_init__(self):
        xy, heading, kappa, s, end, length = _sample_reference(self.pieces, self.ds)
        gap = math.hypot(end[0], end[1])
        if gap > 1e-6 or abs(wrap_angle(end[2])) > 1e-9:
            raise ConfigError(f'track {self.name!r} does not close (gap {gap:.3f} m)')
        object.__setattr__(self, '_xy', xy)
        object.__setattr__(self, '_heading', heading)
        object.__setattr__(self, '_kappa', kappa)
        object.__setattr__(self, '_s', s)
        object.__setattr__(self, 'length', length)
        nxt = np.roll(xy, -1, axis=0)
        object.__setattr__(self, '_seg', nxt - xy)
        object.__setattr__(self, '_seg_len2', np.sum((nxt - xy) ** 2, axis=1))

    # --- lanes -----------------------------------------------------------------------
    def lane_offset(self, lane: int) -> float:
        """Lateral offset of a lane centre from the reference line (lane 0 = rightmost)."""
        if not 0 <= lane < self.n_lanes:
            raise ConfigError(f'lane {lane} does not exist; valid: 0..{self.n_lanes - 1}')
        return (lane - (self.n_lanes - 1) / 2.0) * self.lane_width

    @property
    def half_width(self) -> float:
        """Distance from the reference line to each road edge line, m."""
        return self.n_lanes * self.lane_width / 2.0

    # --- along the line ---------------------------------------------------------------
    def _index(self, s: float) -> tuple[int, float]:
        s = float(s) % self.length
        i = int(np.searchsorted(self._s, s, side='right') - 1)
        return i, s - self._s[i]

    def heading_at(self, s: float) -> float:
        """Direction of travel of the reference line at arc length s, rad."""
        i, rem = self._index(s)
        return float(wrap_angle(self._heading[i] + self._kappa[i] * rem))

    def curvature_at(self, s: float) -> float:
        """Signed curvature at s, 1/m (positive = left turn)."""
        return float(self._kappa[self._index(s)[0]])

    def point_at(self, s: float, lateral: float = 0.0) -> tuple[float, float]:
        """World point at arc length s and lateral offset (left positive)."""
        i, rem = self._index(s)
        seg = self._seg[i]
        frac = rem / math.sqrt(self._seg_len2[i])
        x, y = self._xy[i] + frac * seg
        h = self.heading_at(s)
        return float(x - lateral * math.sin(h)), float(y + lateral * math.cos(h))

    def pose_at(self, s: float, lateral: float = 0.0) -> tuple[float, float, float]:
        """(x, y, heading) at arc length s and lateral offset."""
        x, y = self.point_at(s, lateral)
        return x, y, self.heading_at(s)

    def poses_at(self, s, lateral):
        """Vectorised pose_at: arrays of s and lateral -> (x, y, heading, curvature) arrays."""
        s = np.asarray(s, dtype=float) % self.length
        lateral = np.asarray(lateral, dtype=float)
        i = np.searchsorted(self._s, s, side='right') - 1
        rem = s - self._s[i]
        frac = rem / np.sqrt(self._seg_len2[i])
        base = self._xy[i] + frac[:, None] * self._seg[i]
        heading = (self._heading[i] + self._kappa[i] * rem + math.pi) % (2 * math.pi) - math.pi
        x = base[:, 0] - lateral * np.sin(heading)
        y = base[:, 1] + lateral * np.cos(heading)
        return x, y, heading, self._kappa[i]

    def polyline(self, lateral: float = 0.0, step: float = 2.0) -> np.ndarray:
        """Closed polyline (N, 2) offset `lateral` from the reference line, for drawing."""
        n = max(8, int(self.length / step))
        return np.array([self.point_at(s, lateral) for s in np.linspace(0, self.length, n, False)])

    # --- projection -------------------------------------------------------------------
    def project(self, x: float, y: float, s_hint: float | None = None) -> tuple[float, float]:
        """Closest point of the reference line: (arc length s in [0, L), signed lateral).

        With `s_hint` (the previous projection) only a window of +-40 m around it is
        searched, which is exact whenever the point moved less than that and the track
        never comes back within 40 m of itself; a far answer falls back to the full search.
        """
        if s_hint is not None:
            n = len(self._xy)
            centre = self._index(s_hint)[0]
            half = int(40.0 / self.ds)
            idx = np.arange(centre - half, centre + half + 1) % n
            s, lat, dist = self._project_on(x, y, idx)
            if dist < 20.0:
                return s, lat
        s, lat, _ = self._project_on(x, y, slice(None))
        return s, lat

    def _project_on(self, x: float, y: float, idx):
        xy, seg, seg_len2 = self._xy[idx], self._seg[idx], self._seg_len2[idx]
        rel = np.array([x, y]) - xy
        t = np.clip(np.einsum('ij,ij->i', rel, seg) / seg_len2, 0.0, 1.0)
        diff = rel - t[:, None] * seg
        dist2 = np.einsum('ij,ij->i', diff, diff)
        i = int(np.argmin(dist2))
        s = (self._s[idx][i] + t[i] * math.sqrt(seg_len2[i])) % self.length
        # Signed by the cross product of the segment direction and the offset.
        cross = seg[i, 0] * rel[i, 1] - seg[i, 1] * rel[i, 0]
        dist = math.sqrt(dist2[i])
        return float(s), float(math.copysign(dist, cross)), dist

    def min_clearance(self, skip: float = 60.0) -> float:
        """Smallest distance between reference points more than `skip` m apart along the lap.

        A layout is drivable only when this exceeds the road width by a margin. A lap too
        short to hold two such points gives inf.
        """
        return self.closest_approach(skip)[0]

    def closest_approach(self, skip: float = 60.0) -> tuple[float, float, float]:
        """(distance, s_a, s_b) of the closest reference points > `skip` m apart along."""
        stride = max(1, int(2.0 / self.ds))
        pts, s = self._xy[::stride], self._s[::stride]
        best = (math.inf, 0.0, 0.0)
        # Rows in blocks: the full distance matrix of a long file track would not fit.
        for lo in range(0, len(pts), 512):
            d = np.linalg.norm(pts[lo:lo + 512, None, :] - pts[None, :, :], axis=2)
            along = np.abs(s[lo:lo + 512, None] - s[None, :])
            d[np.minimum(along, self.length - along) <= skip] = np.inf
            i, j = np.unravel_index(int(np.argmin(d)), d.shape)
            if d[i, j] < best[0]:
                best = (float(d[i, j]), float(s[lo + i]), float(s[j]))
        return best


def _highway():
    pieces = [
        Straight(0.0), Arc(100, 90), Straight(120), Arc(60, 90), Arc(120, -90),
        Arc(100, 180), Straight(0.0), Arc(200, 90),
    ]
    return close_loop(pieces, free=(0, 6))


def _oval():
    return [Straight(250.0), Arc(120, 180), Straight(250.0), Arc(120, 180)]


def _chicane():
    pieces = [
        Straight(0.0), Arc(80, 120), Arc(200, -60), Arc(70, 150), Straight(150),
        Arc(90, -60), Arc(110, 150), Straight(0.0), Arc(300, 60),
    ]
    return close_loop(pieces, free=(0, 7))


_LAYOUTS = {
    'highway': (_highway, 'training lap, 1.47 km: left curves of 60-200 m, a 120 m right curve'),
    'oval': (_oval, 'held-out, 1.25 km: two 120 m half circles joined by 250 m straights'),
    'chicane': (_chicane, 'held-out, 1.57 km: S-bends of 70-300 m in both directions'),
}

DEFAULT_TRACK = 'highway'
"""The track everything drives unless told otherwise: the training lap."""

_CACHE: dict[str, Track] = {}
_FILE_CACHE: dict[str, tuple[int, Track]] = {}
_FILE_KEYS = ('name', 'pieces', 'free')
_PIECE_FORMS = '`- straight: LENGTH_M` or `- arc: {radius: R_M, angle: DEG}`'


def track_names() -> tuple[str, ...]:
    """Registered layout names."""
    return tuple(_LAYOUTS)


def is_track_file(name_or_path) -> bool:
    """True when `name_or_path` means a file: a path object, a separator or .yaml/.yml."""
    if isinstance(name_or_path, os.PathLike):
        return True
    text = str(name_or_path)
    seps = [sep for sep in (os.sep, os.altsep, '/') if sep]
    return any(sep in text for sep in seps) or text.lower().endswith(('.yaml', '.yml'))


def get_track(name_or_path: str | os.PathLike = DEFAULT_TRACK) -> Track:
    """The registered layout `name_or_path`, or the track file at that path (see is_track_file).

    Both are cached: registered tracks by name, files by resolved path and modification
    time, so an edited file is read again.
    """
    if is_track_file(name_or_path):
        path = Path(name_or_path)
        try:
            key, mtime = str(path.resolve()), path.stat().st_mtime_ns
        except OSError:
            return load_track_file(name_or_path)  # it raises the missing-file error
        cached = _FILE_CACHE.get(key)
        if cached is None or cached[0] != mtime:
            _FILE_CACHE[key] = (mtime, load_track_file(name_or_path))
        return _FILE_CACHE[key][1]
    name = name_or_path
    if name not in _LAYOUTS:
        raise ConfigError(f'unknown track {name!r}; valid: {", ".join(_LAYOUTS)}, or a path to '
                          'a .yaml track file (docs/tracks.md)')
    if name not in _CACHE:
        _CACHE[name] = Track(name, tuple(_LAYOUTS[name][0]()))
    return _CACHE[name]


# --- track files ----------------------------------------------------------------------
def _flow(value) -> str:
    """A YAML value as one line of flow style, as the user would have written it."""
    text = yaml.safe_dump(value, default_flow_style=True, sort_keys=False, width=10**6)
    text = text.removesuffix('...\n').strip()
    return text if len(text) <= 80 else text[:77] + '...'


def _number(value, what: str, where: str) -> float:
    """`value` as a finite float, or a ConfigError that says what was found."""
    # bool is an int to Python, but `straight: yes` is a typo, not a length.
    if isinstance(value, bool) or not isinstance(value, int | float):
        hint = ''
        if isinstance(value, str):
            try:
                float(value)
                hint = ' (YAML reads exponents like 1e3 as text: write 1000 or 1.0e+3)'
            except ValueError:
                pass
        raise ConfigError(f'{where}: {what} must be a number, got {_flow(value)}{hint}')
    if not math.isfinite(value):
        raise ConfigError(f'{where}: {what} must be finite, got {value}')
    return float(value)


def _parse_piece(item, where: str):
    """One entry of `pieces` as a Straight or Arc (lengths not yet checked against free)."""
    if not isinstance(item, dict) or len(item) != 1 or next(iter(item)) not in (
            'straight', 'arc'):
        raise ConfigError(f'{where}: a piece is exactly one of {_PIECE_FORMS}')
    (kind, value), = item.items()
    if kind == 'straight':
        return Straight(_number(value, 'the straight length', where))
    if not isinstance(value, dict) or set(value) != {'radius', 'angle'}:
        raise ConfigError(f'{where}: an arc needs exactly radius and angle, as in '
                          '`- arc: {radius: 80, angle: -90}` (angle in degrees, + = left)')
    radius = _number(value['radius'], 'the radius', where)
    angle = _number(value['angle'], 'the angle', where)
    if radius < MIN_RADIUS_M:
        raise ConfigError(
            f'{where}: radius {radius:g} m is too tight for the car; the minimum is '
            f'{MIN_RADIUS_M:g} m (its full-lock circle plus the road half width)')
    if angle == 0.0:
        raise ConfigError(f'{where}: an arc of 0 degrees turns nothing; use a straight or '
                          'a non-zero angle (+ = left, - = right)')
    return Arc(radius, angle)


def _parse_free(free, pieces, items, src: str) -> tuple[int, int]:
    """The `free` entry as two distinct indices of straight pieces."""
    straights = [i for i, p in enumerate(pieces) if isinstance(p, Straight)]
    valid = f'valid: two distinct indices of straight pieces, counted from 0 ({straights})'
    if (not isinstance(free, list) or len(free) != 2
            or any(isinstance(i, bool) or not isinstance(i, int) for i in free)):
        raise ConfigError(f'{src}: free must be a list of two piece indices, got '
                          f'{_flow(free)}; {valid}')
    if free[0] == free[1]:
        raise ConfigError(f'{src}: free names piece {free[0]} twice; {valid}')
    for i in free:
        if not 0 <= i < len(pieces):
            raise ConfigError(f'{src}: free index {i} is not a piece (there are '
                              f'{len(pieces)}, 0..{len(pieces) - 1}); {valid}')
        if not isinstance(pieces[i], Straight):
            raise ConfigError(f'{src}: free piece {i} {_flow(items[i])} is not a straight; '
                              f'{valid}')
    return free[0], free[1]


def _piece_index(pieces, s: float) -> int:
    """Index of the piece that arc length `s` lies on."""
    ends = np.cumsum([p.length for p in pieces])
    return min(int(np.searchsorted(ends, s, side='right')), len(pieces) - 1)


def _suggest_free(pieces, skip=()) -> str:
    """A `free` pair of straights (other than `skip`) that closes these pieces, or ''."""
    straights = [i for i, p in enumerate(pieces) if isinstance(p, Straight)]
    for a, i in enumerate(straights):
        for j in straights[a + 1:]:
            # A pair that leaves a 0 m straight unsolved would only trade one error for another.
            if {i, j} == set(skip) or any(
                    pieces[k].length <= 0.0 for k in straights if k not in (i, j)):
                continue
            try:
                solved = close_loop(pieces, (i, j))
            except ConfigError:
                continue
            return (f' (e.g. free: [{i}, {j}] closes it with {solved[i].length:.1f} m and '
                    f'{solved[j].length:.1f} m)')
    return ''


def load_track_file(path: str | os.PathLike) -> Track:
    """Read, check and build the track of a YAML track file (format: docs/tracks.md).

    Every problem raises ConfigError naming the file, the piece at fault (index from 0
    and its text) and what would be valid. Not cached; get_track caches.
    """
    src = str(path)
    path = Path(path)
    example = 'pieces: [{straight: 200}, {arc: {radius: 80, angle: -90}}, ...]'
    try:
        text = path.read_text(encoding='utf-8')
    except FileNotFoundError:
        raise ConfigError(f'{src}: no such track file (looked in {Path.cwd()}); give an '
                          f'existing .yaml file or a registered track: '
                          f'{", ".join(_LAYOUTS)}') from None
    except IsADirectoryError:
        raise ConfigError(f'{src}: is a folder; give a .yaml track file') from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f'{src}: cannot read the track file: {exc}') from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, 'problem_mark', None)
        at = f' at line {mark.line + 1}, column {mark.column + 1}' if mark else ''
        problem = getattr(exc, 'problem', None) or str(exc)
        raise ConfigError(f'{src}: not valid YAML{at}: {problem}') from None
    if not isinstance(data, dict):
        found = 'nothing' if data is None else _flow(data)
        raise ConfigError(f'{src}: a track file is a mapping with keys {", ".join(_FILE_KEYS)} '
                          f'(e.g. {example}); found {found}')
    unknown = [str(k) for k in data if k not in _FILE_KEYS]
    if unknown:
        raise ConfigError(f'{src}: unknown key(s) {", ".join(unknown)}; valid: '
                          f'{", ".join(_FILE_KEYS)}')
    name = data.get('name', path.stem)
    if not isinstance(name, str) or not name.strip():
        raise ConfigError(f'{src}: name must be non-empty text, got {_flow(name)}')
    items = data.get('pieces')
    if not isinstance(items, list) or not items:
        found = 'missing' if 'pieces' not in data else _flow(items)
        raise ConfigError(f'{src}: pieces must be a non-empty list of {_PIECE_FORMS}; '
                          f'found {found}')

    def where(i: int) -> str:
        return f'{src}: piece {i} {_flow(items[i])}'

    pieces = [_parse_piece(item, where(i)) for i, item in enumerate(items)]
    free = _parse_free(data['free'], pieces, items, src) if 'free' in data else ()
    for i, p in enumerate(pieces):
        if isinstance(p, Straight) and p.length < 0.0:
            raise ConfigError(f'{where(i)}: a straight cannot be negative; give a length > 0 '
                              '(or 0 for a free straight)')
        if isinstance(p, Straight) and p.length == 0.0 and i not in free:
            raise ConfigError(f'{where(i)}: a straight of 0 m is only valid as a free one; '
                              'drop it, give it a length > 0, or name it in free')

    turn = sum(p.angle_deg for p in pieces if isinstance(p, Arc))
    # As tight as Track's own heading check, so a file that passes here builds.
    if abs(abs(turn) - 360.0) > 1e-9:
        nearest = math.copysign(360.0, turn) if turn else 360.0
        raise ConfigError(
            f'{src}: the arcs turn {turn:g} degrees in total ({turn - nearest:+g} from '
            f'{nearest:+g}); a loop turns exactly +360 (anticlockwise) or -360 (clockwise)')
    if free:
        try:
            pieces = close_loop(pieces, free)
        except ConfigError as exc:
            named = ' and '.join(f'{i} {_flow(items[i])}' for i in free)
            raise ConfigError(f'{src}: free pieces {named} cannot close the loop: {exc}; '
                              'change the other pieces or free two other straights'
                              f'{_suggest_free(pieces, skip=free)}') from None
    else:
        *_, end, _ = _sample_reference(pieces, 0.5)
        gap = math.hypot(end[0], end[1])
        if gap > 1e-6:
            err = math.degrees(wrap_angle(end[2]))
            raise ConfigError(
                f'{src}: the loop does not close: it ends {gap:.2f} m from its start '
                f'(heading error {err:.2f} degrees); fix the lengths, or give `free: [i, j]`, '
                'two non-parallel straights whose lengths are then solved'
                f'{_suggest_free(pieces)}')
    try:
        track = Track(name, tuple(pieces))
    except ConfigError as exc:
        raise ConfigError(f'{src}: {exc}') from None
    need = 2 * track.half_width + CLEARANCE_MARGIN_M
    gap, s_a, s_b = track.closest_approach()
    if gap < need:
        a, b = sorted((_piece_index(pieces, s_a), _piece_index(pieces, s_b)))
        raise ConfigError(
            f'{src}: the loop crosses or runs too close to itself: {gap:.1f} m between '
            f'pieces {a} {_flow(items[a])} and {b} {_flow(items[b])}; parts of the lap more '
            f'than 60 m apart must stay >= {need:g} m apart (road {2 * track.half_width:g} m '
            f'+ {CLEARANCE_MARGIN_M:g} m shoulders and grass)')
    return track
