"""Variable keys of the factor graph, defined once.

- ``X(k)``: vehicle reference point (east, north, depth) at ping k's transmit time, a
  3-vector (m): the sonar itself without a lever arm (each FLS arrival carries the
  sonar's offsets from it at transmit and receive, :class:`~graphslam.acoustics.model.FlsArrival`);
- ``B(k)``: INS velocity bias β (east, north) at ping k, a 2-vector (m/s);
- ``L(j)``: bottom contact j (east, north, depth), a 3-vector (m);
- ``A(e)``: EOF coefficients of sound speed epoch e, a k-vector (m/s);
- ``S(p)``: seabed plane of patch p, (depth at the patch origin (m), slope
  east, slope north), a 3-vector.

Positions are plain vectors, not poses: the INS heading is far better than
the sonar's bearing (0.05° against 0.3°), so headings enter the acoustic
factor as known quantities and every variable lives in a vector space.
"""

from gtsam.symbol_shorthand import A, B, G, L, S, X

__all__ = ["A", "B", "G", "L", "S", "X"]
