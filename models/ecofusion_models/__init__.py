"""EcoFusion training pipeline (docs/design.md §4, §5, §7, §8).

Modules:

- ``geometry``: RADIATE calibration, radar pixels <-> metres, sensor -> camera
  transforms, pinhole + k1/k2 projection, pseudo-3D BEV box -> camera box
  (a port of ``shared-types/src/calib.rs``).
- ``raster``: lidar points -> BEV and forward images, bit-exact with the Rust port.
- ``fusion``: weighted boxes fusion (``ensemble_boxes``, docs/design.md §5 parameters),
  BEV -> camera conversion of branch outputs, and the fusion loss.
- ``preprocess``: the stems' in-graph resize and normalisation, shared by the
  dataset cache and the exported stem graphs.
- ``radiate``: the RADIATE-layout reader.
- ``dataset``: one training sample per radar frame, plus an on-disk cache.
- ``testvectors``: ``python -m ecofusion_models.testvectors`` writes the JSON
  vectors the Rust service tests itself against.
"""

__version__ = "0.1.0"
