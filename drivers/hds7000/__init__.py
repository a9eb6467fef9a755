"""The Leica HDS 7000 driver over pyserial, speaking crackwatch's own framed protocol.

transport (bytes and deadlines) -> protocol (frames, checksums, point blocks) ->
instrument (the command set; the one layer a bridge to the vendor's interface would
replace) -> driver (the "hds7000" `Scanner` backend: retries, reconnects, resumed
transfers). The wire protocol is specified in docs/protocol.md.
"""

from __future__ import annotations
