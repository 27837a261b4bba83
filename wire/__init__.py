"""The wire layer: what crosses a link, and nothing of the project above it.

MAVLink framing and the fast simulator codec (:mod:`wire.mav`), MAVLink 2 signing
(:mod:`wire.signing`), the tlog reader (:mod:`wire.tlog`), PX4's mode tables
(:mod:`wire.px4_modes`) and the companion's MAVLink contract (:mod:`wire.vio`). Every other
package may import it; it imports none of them (an import-linter contract in
``pyproject.toml``).
"""
