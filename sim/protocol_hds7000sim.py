"""pyserial's handler for `hds7000sim://` URLs: the virtual HDS 7000 in this process.

pyserial looks a URL scheme up as the module `protocol_<scheme>` in each package of
`serial.protocol_handler_packages`; importing `crackwatch.sim.virtual` adds this
package there. All the work is in `crackwatch.sim.links.Serial`.
"""

from __future__ import annotations

from crackwatch.sim.links import Serial

__all__ = ["Serial"]
