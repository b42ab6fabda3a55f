"""Model files of fbl-drake (package data), read with ``importlib.resources``."""

from importlib.resources import files


def model_text(name: str) -> str:
    """Return the text of the shipped model file ``name`` (e.g. ``"double_pendulum.sdf"``).

    Raises:
        FileNotFoundError: if no model file of that name ships with the package.
    """
    resource = files(__name__).joinpath(name)
    if not resource.is_file():
        shipped = sorted(
            p.name for p in files(__name__).iterdir() if p.name.endswith((".sdf", ".urdf"))
        )
        raise FileNotFoundError(f"no model file {name!r} in fbl_drake.models; shipped: {shipped}")
    return resource.read_text(encoding="utf-8")
