"""The study layer: scenario files (:mod:`~roboat.study.scenario`), the paper's experiments
(:mod:`~roboat.study.experiments`, reported by :mod:`~roboat.study.paper_report`), campaigns
(:mod:`~roboat.study.campaign`), and the output folders and run directories they share
(:mod:`~roboat.study.store`: atomic per-run results, resume, the one folder rule)."""
