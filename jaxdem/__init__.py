"""jaxdem: differentiable discrete element method for geomechanics, in JAX."""

__version__ = "0.1.0"

from .cell import Cell as Cell
from .contact import ContactModel as ContactModel, Hertz as Hertz, LinearCoulomb as LinearCoulomb
from .contact import LinearSpringDashpot as LinearSpringDashpot, Mindlin as Mindlin
from .contact import ConstantTorque as ConstantTorque, Jiang as Jiang, RollingSpring as RollingSpring
from .contact import MindlinDeresiewicz as MindlinDeresiewicz, Thornton as Thornton
from .damping import LocalDamping as LocalDamping, ViscousDamping as ViscousDamping
from .energy import energies as energies
from .errors import SimulationError as SimulationError
from .materials import Materials as Materials
from .neighbours import NeighbourSearch as NeighbourSearch
from .simulate import SimState as SimState, System as System, Trajectory as Trajectory
from .simulate import init as init, rollout as rollout, run as run, slot_history as slot_history, step as step, wall_slot_history as wall_slot_history
from .state import Planes as Planes, State as State, box_walls as box_walls, overlaps as overlaps
from .timestep import critical_step as critical_step, hertz_contact_time as hertz_contact_time
from .timestep import rayleigh_step as rayleigh_step, recommended_step as recommended_step, stable_step as stable_step
from . import analysis as analysis, calibrate as calibrate, compensated as compensated, config as config, io as io, job as job, lab as lab
from . import plot as plot, specimen as specimen, vtk as vtk
from .io import open as open  # noqa: A001 - jaxdem.open(path) -> xarray.Dataset
