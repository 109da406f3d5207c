"""The built-in methods, as specs: registered name -> ``"module:Class"``, imported on first use
(:func:`methods.registry.get`), so listing them imports no method and no torch."""

# The names of the method presets (Method.default_config(preset)), declared once: the built-in
# configs (methods/eogs/config.py) define each of them, --help lists them without importing a
# method.
METHOD_PRESETS = ("spec", "paper", "cpu", "tiny")

BUILTIN = {
    "eogs": "methods.eogs.method:EOGSMethod",
    "hlcgs": "methods.hlcgs.method:HLCGSMethod",
    "hlcgs-no-rm": "methods.hlcgs.method:HLCGSNoRM",
    "hlcgs-no-drc": "methods.hlcgs.method:HLCGSNoDRC",
    "hlcgs-no-sls": "methods.hlcgs.method:HLCGSNoSLS",
    "dispersion-reg": "methods.dispersion_reg.method:DispersionRegMethod",
    "eogs-replacement": "methods.replacement.method:EOGSReplacementMethod",
    "eogs-eq1": "methods.eogs.eq1_readout:EOGSEq1Method",
    "hlcgs-eq1": "methods.hlcgs.method:HLCGSEq1",
    "hlcgs-replacement": "methods.hlcgs.method:HLCGSReplacement",
    "3dgs": "methods.gs3d.method:GS3DMethod",
    "2dgs": "methods.surfels.method:Surfel2DGSMethod",
    # the stereo start (docs/stereo.md): each started from a finished `cars` run's DSM
    "eogs-stereo": "methods.eogs.stereo_start:EOGSStereoMethod",
    "hlcgs-stereo": "methods.hlcgs.method:HLCGSStereo",
    "2dgs-stereo": "methods.surfels.method:Surfel2DGSStereo",
    # the classical stereo anchor; runs an external CARS (docs/classical.md)
    "cars": "methods.cars.method:CARSMethod",
}

# Config validators beyond the configs' own ``validate()`` (methods/validation.py): a config
# class (any class in a config's MRO) -> the function that checks it, imported on use.
CONFIG_VALIDATORS = {
    "methods.eogs.config:EOGSConfig": "methods.eogs.validation:validate",
}
