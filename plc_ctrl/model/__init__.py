"""Pure numpy/scipy models of PLC robots (no I/O except the explicit workspace cache).

- :mod:`.kinematics` -- unit and chain transforms, batched FK, :class:`ChainGeometry`
- :mod:`.workspace`  -- enumeration of all N^n configurations, key map, k-d tree, metrics, cache
- :mod:`.ik`         -- k-d tree IK (paper Alg. 2), exact meet-in-the-middle IK, tie-break costs
- :mod:`.locate`     -- every tooth configuration whose tip fits a measured tip
- :mod:`.grid`       -- cell grids in front of the k-d tree (near-masks, single-target index)
- :mod:`.stiffness`  -- firmed compliance (eq. 12 and full beam chain), lever thresholds,
  loosening stiffness, normalised stiffness
- :mod:`.torsion`    -- spine and origami-skin twist

See docs/models.md.
"""
from .kinematics import ChainGeometry, chain_fk, unit_transform

__all__ = ["ChainGeometry", "chain_fk", "unit_transform"]
