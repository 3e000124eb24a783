"""Specimen generation (O'Sullivan ch. 7): size distributions and random packings."""

from .psd import Grading as Grading, LogNormal as LogNormal, Monodisperse as Monodisperse, Uniform as Uniform
