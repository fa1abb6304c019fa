"""Robustness studies: many closed-loop co-simulations over uncertain robots, on Dask.

A study file (TOML, see ``data/studies/*.toml``) names a scenario, the controllers,
the nominal robot they are built from, the plant's true robot and distributions over
its parameters. ``omr-codegen study FILE`` builds each FMU once, runs every sample
through the FMUs (in this process, on a local Dask cluster or on a scheduler),
streams the rows to Parquet as samples finish, and publishes the consolidated
results, the figures and a summary. One module a job, the arrows pointing one way:

- :mod:`.spec`: the study file and its distributions (:func:`load_study`,
  :class:`StudySpec`);
- :mod:`.design`: the samples (:func:`design`, Sobol or Latin hypercube);
- :mod:`.worker`: one sample on a worker (:func:`run_sample`);
- :mod:`.executor`: the samples in this process or on Dask (:func:`execute`);
- :mod:`.store`: the output directory, the Parquet parts, what ``--resume`` keeps;
- :mod:`.analysis`: the statistics (:func:`analyse`);
- :mod:`.figures`: the figures;
- :mod:`.summary`: ``summary.md``, ``summary.json``, the console lines, and reading a
  finished study back (:func:`read_study`, for ``omr-codegen report --study``);
- :mod:`.run`: :func:`run_study`, which composes them.

Who imports whom (``a <- b``: b imports a): ``spec`` <- ``design``, ``worker``;
``spec``, ``design``, ``worker`` <- ``executor``; ``analysis`` <- ``figures``;
``spec``, ``analysis`` <- ``summary``; everything <- ``run``. ``spec``, ``store`` and
``analysis`` import nothing else of the package, and no module imports this
``__init__``, which only re-exports each module's public names.
"""

from omr_codegen.study.analysis import PAWN_MIN_SAMPLES, RunStats, Summary, analyse
from omr_codegen.study.design import design, sample_parameters, unit_design
from omr_codegen.study.executor import MAX_CHUNK, chunks, execute, local_cluster
from omr_codegen.study.figures import figures
from omr_codegen.study.run import Progress, StudyResult, build_study_fmus, publish_study, results_table, run_study, \
    study_digest
from omr_codegen.study.spec import DISTRIBUTIONS, EVERY_WHEEL_DISTANCE, INDICES, MAX_STUDY_SAMPLES, RESULT_KEYS, \
    SAMPLERS, Accuracy, Distribution, ParameterRange, StudySpec, Tie, contact_point, index_columns, load_study, \
    plant_parameter_ranges, shipped_studies, wheel_of_distance
from omr_codegen.study.store import DEFAULT_STUDY_DIR, FINAL_OUTPUTS, PARTS, ResultStore
from omr_codegen.study.summary import INDEX_UNITS, SUMMARY_FORMAT, SUMMARY_VERSION, FinishedStudy, console_lines, \
    gains_by_name, gains_text, markdown, number_text, read_study, sensing_text, summary_record, value_text
from omr_codegen.study.worker import Job, run_sample, run_samples

__all__ = [
    # the study file
    "load_study", "shipped_studies", "StudySpec", "Distribution", "Tie", "Accuracy", "ParameterRange",
    "plant_parameter_ranges", "wheel_of_distance", "contact_point", "index_columns", "RESULT_KEYS", "INDICES",
    "MAX_STUDY_SAMPLES", "SAMPLERS", "DISTRIBUTIONS", "EVERY_WHEEL_DISTANCE",
    # the design, a sample, the executor
    "design", "unit_design", "sample_parameters", "Job", "run_sample", "run_samples", "execute", "chunks",
    "MAX_CHUNK", "local_cluster",
    # the store and the run
    "run_study", "StudyResult", "Progress", "build_study_fmus", "study_digest", "publish_study", "results_table",
    "ResultStore", "PARTS", "FINAL_OUTPUTS", "DEFAULT_STUDY_DIR",
    # the analysis, the figures, the summary
    "analyse", "Summary", "RunStats", "PAWN_MIN_SAMPLES", "figures", "markdown", "console_lines", "summary_record",
    "read_study", "FinishedStudy", "SUMMARY_FORMAT", "SUMMARY_VERSION", "INDEX_UNITS", "number_text",
    "sensing_text", "value_text", "gains_by_name", "gains_text",
]
