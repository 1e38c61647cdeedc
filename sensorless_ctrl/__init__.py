"""sensorless_ctrl: model-based robot motion control on Pinocchio.

The whole flow in a few lines::

    import sensorless_ctrl as sc

    robot = sc.load_robot("catalyst5")                       # nominal model
    plant = sc.Plant.from_nominal(robot, 1.05, payload=sc.PayloadProfile.paper())
    reference = sc.make_reference(robot, "circle", duration_s=2.0)
    observer = sc.LevantDifferentiator(robot, dt_s=1e-4)
    controller = sc.SuperTwisting(robot, dt_s=1e-4)
    result = sc.simulate(plant, observer, controller, reference, 2.0)
    print(sc.compute_metrics(result).iae)

Write your own controller by subclassing :class:`Controller` (one method,
``update``), or your own observer by subclassing :class:`Observer`. Write its arithmetic
with the backend ``ops`` it is handed (``ops.sqrt``, ``ops.rnea``, ``ops.difference``, ...):
the Python engine evaluates it, and the compiled engine and
:func:`sensorless_ctrl.symbolic.export_law` trace the same code.
"""

from sensorless_ctrl.backend import Backend, Measurement, NumpyBackend
from sensorless_ctrl.controllers import (
    CONTROLLERS,
    ComputedTorque,
    Controller,
    DisturbanceObserverCTC,
    OperationalSpace,
    PDGravity,
    SlidingModeBoundaryLayer,
    SlotineLi,
    SuperTwisting,
    TaskSpaceController,
    TaskSpaceSuperTwisting,
)
from sensorless_ctrl.engine.select import ENGINES, EngineFallbackWarning, run_on_engine
from sensorless_ctrl.errors import (
    InvalidParameterError,
    InverseKinematicsError,
    NotCompilableError,
    OutputExistsError,
    RobotLoadError,
    ScenarioError,
    SensorlessCtrlError,
    SimulationDivergedError,
    UndeclaredReadError,
    UnknownNameError,
)
from sensorless_ctrl.metrics import Metrics, compute_metrics
from sensorless_ctrl.observers import (
    OBSERVERS,
    ArbitraryOrderDifferentiator,
    DirtyDerivative,
    DiscreteHomogeneousDifferentiator,
    FilteringDifferentiator,
    FiniteDifference,
    HighGainObserver,
    LevantDifferentiator,
    Observer,
    OptimalRobustExactDifferentiator,
    TrueState,
    VelocitySensor,
    observer_label,
)
from sensorless_ctrl.plant import (
    Disturbance,
    Friction,
    MeasurementNoise,
    PayloadProfile,
    Plant,
    Pulse,
    Sinusoid,
    Step,
    paper_disturbance,
)
from sensorless_ctrl.references import (
    Circle,
    CustomPath,
    FunctionReference,
    IKOptions,
    Rose,
    Segment,
    SinusoidalJointReference,
    TaskSpaceReference,
    TimeLaw,
    make_reference,
)
from sensorless_ctrl.robot import Robot, load_robot
from sensorless_ctrl.run import Run
from sensorless_ctrl.scenario import Scenario, gentle_scenarios, load_scenario, paper_geometry_scenarios
from sensorless_ctrl.simulate import SimulationResult, simulate

__version__ = "0.1.0"

__all__ = [
    "CONTROLLERS",
    "ENGINES",
    "OBSERVERS",
    "ArbitraryOrderDifferentiator",
    "Backend",
    "Circle",
    "ComputedTorque",
    "Controller",
    "CustomPath",
    "DirtyDerivative",
    "DiscreteHomogeneousDifferentiator",
    "Disturbance",
    "DisturbanceObserverCTC",
    "EngineFallbackWarning",
    "FilteringDifferentiator",
    "FiniteDifference",
    "Friction",
    "FunctionReference",
    "HighGainObserver",
    "IKOptions",
    "InvalidParameterError",
    "InverseKinematicsError",
    "LevantDifferentiator",
    "Measurement",
    "MeasurementNoise",
    "Metrics",
    "NotCompilableError",
    "NumpyBackend",
    "Observer",
    "OperationalSpace",
    "OptimalRobustExactDifferentiator",
    "OutputExistsError",
    "PDGravity",
    "PayloadProfile",
    "Plant",
    "Pulse",
    "Robot",
    "RobotLoadError",
    "Rose",
    "Run",
    "Scenario",
    "ScenarioError",
    "Segment",
    "SensorlessCtrlError",
    "SimulationDivergedError",
    "SimulationResult",
    "Sinusoid",
    "SinusoidalJointReference",
    "SlidingModeBoundaryLayer",
    "SlotineLi",
    "Step",
    "SuperTwisting",
    "TaskSpaceController",
    "TaskSpaceReference",
    "TaskSpaceSuperTwisting",
    "TimeLaw",
    "TrueState",
    "UndeclaredReadError",
    "UnknownNameError",
    "VelocitySensor",
    "compute_metrics",
    "gentle_scenarios",
    "load_robot",
    "load_scenario",
    "make_reference",
    "observer_label",
    "paper_disturbance",
    "paper_geometry_scenarios",
    "run_on_engine",
    "simulate",
]
