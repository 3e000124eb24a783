"""Contact laws, written for one pair and composed by :class:`ContactModel`."""

from .geometry import Contact as Contact, sphere_plane as sphere_plane, sphere_sphere as sphere_sphere
from .model import ContactModel as ContactModel, ContactOutput as ContactOutput
from .normal import Hertz as Hertz, LinearSpringDashpot as LinearSpringDashpot, Thornton as Thornton, damping_ratio as damping_ratio
from .rolling import ConstantTorque as ConstantTorque, Jiang as Jiang, RollingSpring as RollingSpring
from .tangential import LinearCoulomb as LinearCoulomb, Mindlin as Mindlin, MindlinDeresiewicz as MindlinDeresiewicz
from .tangential import spring_slider as spring_slider
