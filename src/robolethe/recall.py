"""Opening an LTM to read with recall: images kept only as latents come back decoded.

The store reads raw fields itself and is given a decoder for latents
(:class:`~robolethe.store.base.DecoderFactory`); this module gives it the encoder package's,
which loads PyTorch only when a latent is first decoded.
"""

from __future__ import annotations

import os

from robolethe.store import SQLiteReader

__all__ = ["open_ltm"]


def open_ltm(path: str | os.PathLike[str]) -> SQLiteReader:
    """Open an existing LTM read-only; images kept only as latents are recalled (decoded by
    the encoder stored in the LTM, which needs the ``encoder`` extra).

    Raises:
        StoreError: no such file; NotAnLTMError: the file is not an LTM.
    """
    from robolethe.encoders import load_decoder
    from robolethe.store import open_ltm as open_store

    return open_store(path, decoder=load_decoder)
