"""`SimConfig`: everything one `World` is built from, shared by the scene, cameras and stepping.

It lives apart from `world.py` so the modules that build parts of the world can take it
without importing the orchestrator that imports them.
"""

from dataclasses import dataclass, field

from curla_sim.camera import CameraConfig
from curla_sim.configtools import section_config
from curla_sim.errors import ConfigError
from curla_sim.track import DEFAULT_TRACK
from curla_sim.traffic import TrafficConfig
from curla_sim.vehicle import VehicleConfig


@dataclass(frozen=True)
class SimConfig:
    """Everything the world needs; the defaults are the paper's setup (160x80 camera)."""

    track: str = DEFAULT_TRACK
    """Registered layout name (curla_sim.track.track_names()) or path to a YAML track file."""
    control_period: float = 0.05
    """Seconds of sim time per control step (20 Hz)."""
    substeps: int = 5
    """Physics substeps per control step."""
    camera: CameraConfig = field(default_factory=CameraConfig)
    """Dashboard camera."""
    segmentation: bool = False
    """Also render the segmentation mask every step."""
    max_traffic: int = 30
    """Traffic bodies created up front; an episode may use 0..max_traffic."""
    use_brake: bool = False
    """Accept a brake command (paper: brake off)."""
    vehicle: VehicleConfig = field(default_factory=VehicleConfig)
    """Ego force model."""
    traffic_model: TrafficConfig = field(default_factory=TrafficConfig)
    """Non-player car behaviour."""

    def __post_init__(self):
        if not (0.0 < self.control_period <= 1.0):
            raise ConfigError(f'control_period must be in (0, 1] s, got {self.control_period}')
        if not (1 <= self.substeps <= 100):
            raise ConfigError(f'substeps must be in 1..100, got {self.substeps}')
        if not (0 <= self.max_traffic <= 60):
            raise ConfigError(f'max_traffic must be in 0..60, got {self.max_traffic}')
        if self.camera.width < 8 or self.camera.height < 8:
            raise ConfigError('camera must be at least 8x8 px')

    @classmethod
    def from_params(cls, p: dict) -> 'SimConfig':
        """From the sim node's start-up parameters (curla.yaml's `curla_sim` section)."""
        return section_config(SimParams, p).sim_config()

    @property
    def physics_dt(self) -> float:
        """Length of one physics substep, s."""
        return self.control_period / self.substeps

    @property
    def control_period_ns(self) -> int:
        """Control period in integer nanoseconds (the stamp increment)."""
        return int(round(self.control_period * 1e9))


@dataclass(frozen=True)
class SimParams:
    """The sim node's start-up parameters: a flat `SimConfig` plus the chase view's."""

    track: str = SimConfig.track
    """Registered layout name (curla_sim.track.track_names()) or path to a YAML track file."""
    control_period: float = SimConfig.control_period
    """Seconds of sim time per control step."""
    substeps: int = SimConfig.substeps
    """Physics substeps per control step."""
    camera_width: int = CameraConfig.width
    """Dashboard camera width, px."""
    camera_height: int = CameraConfig.height
    """Dashboard camera height, px."""
    segmentation: bool = SimConfig.segmentation
    """Also render and publish the segmentation mask every step."""
    max_traffic: int = SimConfig.max_traffic
    """Traffic bodies created up front; an episode may use 0..max_traffic."""
    use_brake: bool = SimConfig.use_brake
    """Accept a brake command (paper: brake off)."""
    publish_chase: bool = False
    """Also render and publish a chase-camera view every step (for videos)."""
    chase_width: int = 640
    """Chase view width, px."""
    chase_height: int = 360
    """Chase view height, px."""

    def sim_config(self) -> SimConfig:
        """The SimConfig these parameters describe (its own checks apply)."""
        return SimConfig(
            track=self.track, control_period=float(self.control_period),
            substeps=int(self.substeps),
            camera=CameraConfig(width=int(self.camera_width), height=int(self.camera_height)),
            segmentation=bool(self.segmentation), max_traffic=int(self.max_traffic),
            use_brake=bool(self.use_brake))
