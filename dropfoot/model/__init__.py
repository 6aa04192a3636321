"""The model: numeric backends, units, parameters with provenance and parameter sets (values per
component with unit and provenance), the equations (written once),
the subsystems assembled from them, the gait (normative curve, contact law, cycle timing) and the
statics of the PAM sizing (§4.1). Imports nothing from the rest of the package."""
