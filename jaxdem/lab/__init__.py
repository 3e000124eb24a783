"""Virtual laboratory: controlled element tests on periodic cells and wall boxes.

* :mod:`~jaxdem.lab.stress`      Love-Weber and boundary stress, p, q, principal stresses (in jit)
* :mod:`~jaxdem.lab.control`     stages of mixed strain/stress control and the servo; ``lab_step``
* :mod:`~jaxdem.lab.runner`      host-side stage runner (chunks, reallocation, stop criteria)
* :mod:`~jaxdem.lab.quasistatic` unbalanced-force ratio, inertial number, density scaling
* :mod:`~jaxdem.lab.packing`     random periodic packings and their preparation
* :mod:`~jaxdem.lab.scenes`      ready-made tests (isotropic, triaxial, oedometric, constant volume,
                                 simple shear; wall-box triaxial) returning xarray Datasets
* :mod:`~jaxdem.lab.results`     records -> xarray Dataset (stress path, strains, void ratio, coordination)
"""

from .control import LabState as LabState
from .control import Measurement as Measurement
from .control import Stage as Stage
from .control import lab_step as lab_step
from .quasistatic import inertial_number as inertial_number
from .quasistatic import scale_density as scale_density
from .quasistatic import unbalanced_force_ratio as unbalanced_force_ratio
from . import results as results
from .runner import begin as begin
from .runner import converged as converged
from .runner import run_stage as run_stage
from .runner import run_stages as run_stages
from .stress import boundary_stress as boundary_stress
from .stress import contact_stress as contact_stress
from .stress import invariants as invariants
