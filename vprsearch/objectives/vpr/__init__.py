"""The VPR trial: its settings (``config``), build + train + evaluate (``fit``), its scores
(``scoring``), what it records (``record``) and the objective itself (``trial.vpr_objective``).

No names are imported here: every module but ``config`` loads torch, and an import here would
load it for any of them."""
