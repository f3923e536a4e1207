"""Topic and service names of the CuRLA graph, and the fields of its JointState records.

One place for every name, so nodes, the recorder and the bag tools cannot drift apart.
See the topic table in README.md.
"""

import functools

from curla_sim.types import RANGE_M

CLOCK = '/clock'
IMAGE = '/camera/image_raw'              # sensor_msgs/Image rgb8, sim -> encoder
CAMERA_INFO = '/camera/camera_info'      # sensor_msgs/CameraInfo, sim
CHASE_IMAGE = '/camera/chase/image_raw'  # sensor_msgs/Image rgb8, chase view, sim (optional)
SEGMENTATION = '/camera/segmentation'    # sensor_msgs/Image mono8 class ids, sim (optional)
ODOM = '/odom'                           # nav_msgs/Odometry, sim
STATUS = '/vehicle/status'               # sensor_msgs/JointState (STATUS_FIELDS), sim
COLLISION = '/collision'                 # sensor_msgs/JointState (COLLISION_FIELDS), sim
CONTROL = '/vehicle/control'             # sensor_msgs/JointState (CONTROL_FIELDS), agent -> sim
LATENT = '/vae/latent'                   # sensor_msgs/Image 32FC1 1 x z_dim, encoder -> agent
REWARD = '/trainer/reward'               # sensor_msgs/JointState (REWARD_FIELDS), trainer
EPISODE = '/trainer/episode'             # std_msgs/String, JSON summary per episode, trainer
AGENT_METRICS = '/agent/metrics'         # sensor_msgs/JointState, per PPO update, agent

SIM_RESET = '/sim/reset'                 # std_srvs/Trigger: reset with the sim's parameters
AGENT_SAVE = '/agent/save'               # std_srvs/Trigger: write the agent checkpoint
AGENT_LOAD = '/agent/load'               # std_srvs/Trigger: read the agent checkpoint

WORKER_NAMES = (CLOCK, IMAGE, CAMERA_INFO, CHASE_IMAGE, SEGMENTATION, ODOM, STATUS, COLLISION,
                CONTROL, LATENT, REWARD, SIM_RESET)
"""The names each rollout worker (one sim + encoder loop) has of its own: under /w<k> with
several workers, as they are with one (README, "Workers"). The rest are the run's."""


def worker_namespace(worker: int, workers: int) -> str:
    """The namespace of worker `worker` of `workers`: '' with one (today's names), '/w<k>'."""
    if not 0 <= int(worker) < int(workers):
        raise ValueError(f'worker {worker} out of range for {workers} worker(s)')
    return '' if int(workers) == 1 else f'/w{int(worker)}'


def parse_workers(text: str, name: str = 'idle_workers') -> frozenset[int]:
    """The worker numbers of a comma-separated list ('' = none); ValueError if malformed.

    `name` is the parameter or option the list came from, for the error.
    """
    try:
        return frozenset(int(part) for part in str(text).split(',') if part.strip())
    except ValueError:
        raise ValueError(f'{name} must be comma-separated worker numbers, '
                         f'got {text!r}') from None


@functools.cache
def worker_topic(name: str) -> tuple[int | None, str]:
    """(worker, per-worker name) of a topic or service; `scoped`'s inverse.

    '/w1/vehicle/status' -> (1, '/vehicle/status'); a per-worker name at the root (one
    worker) is worker 0's: '/vehicle/status' -> (0, '/vehicle/status'); a name of the run
    ('/trainer/episode') or any other -> (None, name).
    """
    if name in WORKER_NAMES:
        return 0, name
    head, sep, rest = name[1:].partition('/')
    if (name.startswith('/w') and sep and head[1:].isdigit() and f'/{rest}' in WORKER_NAMES
            and head == f'w{int(head[1:])}'):
        return int(head[1:]), f'/{rest}'
    return None, name


def scoped(name: str, namespace: str) -> str:
    """A worker's own topic or service: `name` under `namespace` ('' or '/' leaves it)."""
    if name not in WORKER_NAMES:
        raise ValueError(f'{name} is not a per-worker name; those are {", ".join(WORKER_NAMES)}')
    return f'{namespace.rstrip("/")}{name}'


CONTROL_FIELDS = ('steer', 'throttle')
COLLISION_FIELDS = ('impulse_x', 'impulse_y', 'impulse_z', 'intensity', 'other_body')
STATUS_FIELDS = (
    'step', 'episode', 'eval', 'steer', 'throttle', 'brake', 'speed_mps', 'speed_kmh',
    'd', 'alpha', 'progress', 'laps', 'collision_intensity', 'collision_other',
    'x', 'y', 'yaw', 'gap_m', 'closing_mps',
)
STATUS_LATER_FIELDS = {'gap_m': RANGE_M, 'closing_mps': 0.0}
"""Status fields that came later (the range sensor, curla_sim.types.RANGE_NAMES), with the
value a status without them means: no car in range."""
REWARD_FIELDS = ('reward', 'done', 'truncated', 'episode', 'step')
AGENT_METRICS_FIELDS = (
    'policy_loss', 'value_loss', 'entropy', 'approx_kl', 'clip_fraction', 'std',
    'explained_variance', 'loss', 'rollout_len', 'mean_reward', 'n_updates', 'n_transitions',
)
