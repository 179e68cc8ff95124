"""Pure numpy models of the DP ship of Xia, Xue & Jiao (2017).

Nothing in this package imports FMI: the FMU wrappers in ``fmus/`` and the tests call the same
functions. Equation numbers ("eq. N") are those of the paper; notation follows Fossen (2011):
``eta = [x, y, psi]`` (earth-fixed, north-east-heading), ``nu = [u, v, r]`` (body-fixed),
``tau = [X, Y, N]`` (body-fixed force, force, moment).

Every module uses relative imports only, so that ``orchestration/build.py`` can bundle a copy of
this package inside each FMU under a name of its own (pythonfmu shares one interpreter and one
``sys.modules`` between all FMUs of a process).
"""

__version__ = "0.1.0"
