"""Rewrite models/manifest.json from the model files beside it: ``python -m bpc.models``.

Run it after adding or retraining a shipped model; tests/test_models_faults.py checks that the manifest
lists exactly the shipped files with their current hashes.
"""

from __future__ import annotations

import json
from pathlib import Path

from bpc.compiler.safeio import atomic_write_text
from bpc.runtime.dnn import MANIFEST, manifest_of

if __name__ == "__main__":
    here = Path(__file__).resolve().parent
    atomic_write_text(here / MANIFEST, json.dumps(manifest_of(here), indent=1, sort_keys=True) + "\n")
    print(here / MANIFEST)
