// expect: line 2: unknown overlay 'fps'
overlays(["frame", "fps"]);
