"""surgvision: surgical instrument detection and pose.

Two halves share this package. :mod:`surgvision.mapping` maps the instruments on a scrub-nurse
table from several robot-held views by multi-view voting (Badilla-Solórzano et al., IJCARS 2023),
on per-view instance predictions from :mod:`surgvision.detection`. :mod:`surgvision.pose` detects
tools and their 2D pose in surgical video with a rigid part mixtures model (Wesierski &
Jezierska, MedIA 2018). Both build on :mod:`surgvision.io`, :mod:`surgvision.geometry` and
:mod:`surgvision.features`; :mod:`surgvision.sim` makes data for demos and tests. Importing this
package imports none of them, so that ``surgvision --help`` stays instant.
"""

__version__ = "0.2.0"

from surgvision.errors import InputError, SurgvisionError  # noqa: E402

__all__ = ["SurgvisionError", "InputError", "__version__"]
