"""The fleet protocol: Zenoh key expressions, message schemas, signed model releases.

No torch and no simulator here: a bus, the cloud's ingest and the release gate all import it.
Modules (docs/PROTOCOL.md):

- ``keys``: every key expression, built and parsed in one place
- ``messages``: the pydantic schemas on the wire, each with a ``protocol`` version
- ``manifest``: the canonical model manifest, ed25519 keys, signing and verifying
- ``release``: the OTA acceptance rules (pure) and their rejection reasons
- ``artifact``: a checkpoint directory packed into one deterministic tar file, and unpacked
- ``link``: a small adapter over zenoh-python, with an in-memory twin for tests
- ``router``: an in-process router-mode Zenoh session (the embedded default, tests)
- ``receiver``: the reference clip receiver (validate, store, dedupe, ack)
- ``publisher``: the model publisher (announce, serve artifacts)
"""

PROTOCOL_VERSION = 1

__all__ = ["PROTOCOL_VERSION"]
