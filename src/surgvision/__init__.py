"""surgvision: surgical instrument detection and pose.

Two halves share this package: ``surgvision.table`` maps the instruments on a scrub-nurse table
from several robot-held views (multi-view voting, Badilla-Solórzano et al. 2023), and
``surgvision.pose`` (to come) estimates tool pose in surgical video (rigid part mixtures model,
Wesierski & Jezierska 2018). Heavy libraries are imported lazily so that ``surgvision --help``
stays instant.
"""

__version__ = "0.1.0"

from surgvision.errors import InputError, SurgvisionError  # noqa: E402

__all__ = ["SurgvisionError", "InputError", "__version__"]
