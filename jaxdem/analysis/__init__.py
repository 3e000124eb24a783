"""Interpretation of DEM results: stress, strain, fabric, packing and the force network
(O'Sullivan 2011, ch. 9-10).

Every measure reads anything :func:`frames` understands -- a State, a
SimState with its System, a Trajectory with a State, an xarray Dataset or a
results file -- and returns an xarray Dataset with named dimensions
(``time``, ``particle``, ``i``/``j`` for tensor components, ...), coordinates
and units. Stress and strain are **compression positive**.

    import jaxdem.analysis as da
    f = da.frames(traj, state)          # once; measures accept it directly
    da.stress(f).p                       # Love-Weber mean stress per frame
    da.fabric(f).a                       # fabric anisotropy
    da.coordination(f).Z_mechanical

The array kernels (``love_weber``, ``invariants``, ``best_fit_gradient``,
``fabric_tensor``, ``anisotropy``, ``fourier_2d``) are pure and run on NumPy or
JAX arrays, also under ``jit``.
"""

from .fabric import anisotropy as anisotropy
from .fabric import fabric as fabric
from .fabric import fabric_tensor as fabric_tensor
from .fabric import fourier_2d as fourier_2d
from .fabric import rose as rose
from .fabric import rose_3d as rose_3d
from .frames import Frames as Frames
from .frames import frames as frames
from .network import contact_graph as contact_graph
from .network import force_distribution as force_distribution
from .network import strong_weak as strong_weak
from .packing import clipped_volume as clipped_volume
from .packing import coordination as coordination
from .packing import porosity as porosity
from .packing import rattlers as rattlers
from .strain import best_fit_gradient as best_fit_gradient
from .strain import best_fit_strain as best_fit_strain
from .strain import delaunay_strain as delaunay_strain
from .strain import strain_invariants as strain_invariants
from .strain import strain_of as strain_of
from .stress import boundary_stress as boundary_stress
from .stress import invariants as invariants
from .stress import love_weber as love_weber
from .stress import particle_stress as particle_stress
from .stress import stress as stress
