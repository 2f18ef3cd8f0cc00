"""The learner's live dashboard: the HTTP server and page (`server`, `static/`), the collector of
bus metrics (`data`, `series`), the evaluation chart's data (`evals`) and the episode board (`board`)."""
