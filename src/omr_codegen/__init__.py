"""omr_codegen: passivity-based output-feedback control (POFC) of a three-wheeled
omnidirectional mobile robot, from first-principles model to verified C and FMUs.

The pipeline, one module per stage::

    spec -> model (derive) -> passivity (certify) -> observer -> lower -> emit
         -> fmu (package) -> cosim -> metrics -> report
"""

__version__ = "0.1.0"
