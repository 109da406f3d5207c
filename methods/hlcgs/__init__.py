"""HLC-GS: height-layer consistency on the EOGS backbone (paper section 3)."""
from .config import HLCConfig
from .layers import HLCLosses, LayerStats, assign_layers, height_dispersion, hlc_losses, layer_statistics
from .schedule import eta, hlc_active

__all__ = ["HLCConfig", "HLCLosses", "LayerStats", "assign_layers", "eta", "height_dispersion",
           "hlc_active", "hlc_losses", "layer_statistics"]
