"""dsam_companion: flight-control companion for the DSAM aerial manipulator.

Conventions used everywhere in the package:
- Quaternions are [w, x, y, z], Hamilton product, q_IB rotates B vectors into I.
- Generalized coordinates q = [p_b (3, m, world), q_b (4, [w,x,y,z]), eta (2, rad)];
  generalized velocities v = [v_b (3, m/s, world), omega_b (3, rad/s, body), eta_dot (2, rad/s)].
- Units and frames are part of names: ``v_b_world``, ``omega_b_body``, ``cutoff_hz``.
"""

__version__ = "0.1.0"
