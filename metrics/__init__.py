"""DSM evaluation: truth reading, masks, rigid registration, metrics, analyses, timing.

Independent of ``methods`` and ``bench`` (imports neither).
"""
from metrics.analyses import confidence_bins, error_quartiles, risk_localisation, roi_metrics
from metrics.errors import EvaluationError
from metrics.evaluate import Evaluation, evaluate, evaluate_common, restrict
from metrics.protocols import PROTOCOLS, Protocol, get_protocol
from metrics.raster_io import Raster, RasterError, read_raster, write_raster
from metrics.registration import register
from metrics.scores import error_metrics
from metrics.timing import PhaseTimer, memory_summary, peak_cuda_bytes, peak_rss_bytes
from metrics.truth import Truth, TruthError, read_truth, truth_from_arrays

__all__ = ["evaluate", "evaluate_common", "restrict", "Evaluation", "EvaluationError",
           "PROTOCOLS", "Protocol", "get_protocol", "read_truth", "truth_from_arrays", "Truth",
           "TruthError",
           "Raster", "RasterError", "read_raster", "write_raster", "register", "error_metrics",
           "confidence_bins", "error_quartiles", "risk_localisation", "roi_metrics",
           "PhaseTimer", "memory_summary", "peak_rss_bytes", "peak_cuda_bytes"]
