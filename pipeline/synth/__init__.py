"""A synthetic AMOS-like webcam archive with ground truth (the demo's and the tests' data).

Modules:
- `archive`: the archive generator (`SynthConfig`, `generate_archive`, the camera kinds) and
  its `truth.json`.
- `scene`: procedural outdoor scenes, the static layers of one camera.
- `views`: where a camera looks (its views' homographies) and how it shakes.
- `light`: daylight, the sun's direction, cast shadows, sky, street lamps, weather, seasons.
- `render`: one frame of a camera from its scene, light, weather and moving content.
- `moving`: cars and water, the content the dynamic filter must reject.
- `overlay`: burnt-in station logos and clocks.
"""
