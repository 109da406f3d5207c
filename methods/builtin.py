"""The built-in methods, as specs: registered name -> ``"module:Class"``, imported on first use
(:func:`methods.registry.get`), so listing them imports no method and no torch."""

BUILTIN = {
    "eogs": "methods.eogs.method:EOGSMethod",
    "eogs-fixed": "methods.eogs.method:EOGSFixedMethod",
    "hlcgs": "methods.hlcgs.method:HLCGSMethod",
    "hlcgs-no-rm": "methods.hlcgs.method:HLCGSNoRM",
    "hlcgs-no-drc": "methods.hlcgs.method:HLCGSNoDRC",
    "hlcgs-no-sls": "methods.hlcgs.method:HLCGSNoSLS",
    "dispersion-reg": "methods.dispersion_reg.method:DispersionRegMethod",
    "eogs-replacement": "methods.replacement.method:EOGSReplacementMethod",
}
