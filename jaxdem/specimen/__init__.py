"""Specimen generation (O'Sullivan ch. 7): size distributions, random packings, compaction, deposition.

- :mod:`~jaxdem.specimen.psd`: monodisperse, uniform, lognormal and grading-curve size distributions, by number or mass;
- :mod:`~jaxdem.specimen.generate`: random sequential addition without overlap in a box (optionally periodic) or a cylinder;
- :mod:`~jaxdem.specimen.compact`: radius expansion to a target porosity or stress, periodic-cell compaction to a target stress, gravitational deposition;
- :func:`save` / :func:`load`: specimens in the results-file format;
- :func:`quality`: porosity, coordination, homogeneity by layer, fabric and stress isotropy in one report.
"""

from . import compact as compact, generate as generate, psd as psd
from .files import load as load, save as save
from .quality import quality as quality
from .generate import Box as Box, Cylinder as Cylinder, GenerationError as GenerationError, random_packing as random_packing
from .psd import Grading as Grading, LogNormal as LogNormal, Monodisperse as Monodisperse, Uniform as Uniform
