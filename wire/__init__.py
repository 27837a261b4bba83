"""The wire layer: what crosses a link or a file, and nothing of the project above it.

MAVLink framing, the fast simulator codec, MAV_RESULT and PX4's force-disarm number
(:mod:`wire.mav`), MAVLink 2 signing and the one signing-key parser (:mod:`wire.signing`),
the tlog reader (:mod:`wire.tlog`), PX4's mode table (:mod:`wire.px4_modes`), the
companion's MAVLink contract (:mod:`wire.vio`), every Zenoh key and payload codec
(:mod:`wire.zenoh_keys`) and the one JSON config reader with the file formats' schemas
(:mod:`wire.config`, ``wire/schemas/``). Every other package may import it; it imports
none of them (an import-linter contract in ``pyproject.toml``).
"""
