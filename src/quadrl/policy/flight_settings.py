"""Reading a flight-settings block of a policy file's metadata (``position_integral``,
``motor_allocation``) into its frozen settings class, with one line naming the file and the field
for anything else. The settings classes validate their own values."""

from __future__ import annotations


def settings_from_metadata(cls, metadata: dict, key: str, fields, where: str):
    """``cls(**metadata[key])``, or None where the metadata has no such block; ``ValueError`` (one
    line, prefixed with ``where``) for a block that is not an object, names unknown ``fields`` or
    holds a value ``cls`` refuses."""
    saved = metadata.get(key)
    if saved is None:
        return None
    known = sorted(fields)
    if not isinstance(saved, dict):
        raise ValueError(f"{where}: {key} must be an object of {known}, not {saved!r}")
    unknown = sorted(set(saved) - set(known))
    if unknown:
        raise ValueError(f"{where}: {key} has unknown field(s) {unknown}; known: {known}")
    try:
        return cls(**saved)
    except ValueError as err:
        raise ValueError(f"{where}: {err}") from None
