"""Many cases of one scene, one batch path: a study (``definition``), its cases and seeds
(``cases``), the resumable log (``case_log``), the record of a case (``records``), the analysis
(``analysis``), the orchestration (``study``) on an executor (``executors``); a scenario's
sweep compiles to a study (``runner``). See docs/studies.md."""
