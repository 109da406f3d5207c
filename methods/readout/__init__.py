"""Readout variants: a finished model of another method exported with a different altitude
readout (the paper's eq. 1 instead of EOGS's background blend), training unchanged."""
