"""The 3D viewer: ``scene`` (what is drawn, numpy), ``meshcat_scene`` (drawing, server, page), ``browser`` (Chromium
screenshots)."""
