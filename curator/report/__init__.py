"""`amos-curator report`: what a store holds and, against a synthetic archive's
`truth.json`, how accurate each stage was.

Modules:
- `summary`: the truth-free report a real archive gets (funnel, reasons, registration
  quality, review, exports, runs; text and HTML).
- `truth`: camera selection, views, overlays and places against the truth.
- `accuracy`: every accuracy section of `report --truth` together, as data and as text.
- `conditions`: where each acquisition condition (night, dusk, fog, snow ...) goes.
- `sky`: the sky detector against the true per-image sky fractions.
"""
