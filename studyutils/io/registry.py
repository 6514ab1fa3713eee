"""The registry of external data files: name, sha256 and a public download address.

Nothing fetched is committed. A file is found, in this order:

1. in the local mirror named by ``STUDYUTILS_DATA_MIRROR`` (same relative layout as the
   registry's ``path``), verified against its sha256 and used in place;
2. in the download cache (``STUDYUTILS_CACHE_DIR``, default ``data/cache``), verified by pooch;
3. downloaded by pooch from its public address into the cache, verified.

A file whose hash does not match is refused (never used, never overwritten silently). With
neither a mirror nor the network, the error names the variable and the address.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from urllib.parse import quote

import pooch

from studyutils.study import paths


class DataError(RuntimeError):
    """A data file is missing, unreachable or corrupted."""


@dataclass(frozen=True)
class DataFile:
    """One registry entry."""

    name: str
    path: str
    """Relative path inside the mirror and the cache."""
    sha256: str
    url: str
    """Public download address (a raw file at a fixed commit of a public repository)."""
    description: str
    licence: str
    stated: dict
    """Facts stated by the data's documentation, checked by the notebooks against what is read."""


def _github_raw(repo: str, commit: str, path: str) -> str:
    return f"https://raw.githubusercontent.com/{repo}/{commit}/{quote(path)}"


_BAG = ("OpenNavigationSurface/BAG", "3d4c1c03c88313c3c196eee0e94159247a71564a")
_GMT = ("GenericMappingTools/gmtserver-admin", "48f85cd4c196283abe769ef0c96df0800836aa16")

REGISTRY: dict[str, DataFile] = {
    f.name: f
    for f in [
        DataFile(
            name="navo_jd211_bag",
            path="navo_jd211_bag/JD211_public_Release_1-4_UTM.bag",
            sha256="8f2e1db156697c67ac565dacab807a7acfdaffe62b3490d83541c2f47107a3e8",
            url=_github_raw(*_BAG, "examples/sample-data/NAVO_data/JD211_public_Release_1-4_UTM.bag"),
            description="US Navy NAVO survey JD211, gridded multibeam surface (BAG), Bering Strait, UTM",
            licence="BSD-3-Clause repository; data marked Public Release",
            stated={"resolution_m": 2.0, "shape_rows_cols": [1478, 1707], "depth_min_m": -52.96, "depth_max_m": -50.99,
                    "depth_precision_m": 0.01},
        ),
        DataFile(
            name="navo_jd211_xml",
            path="navo_jd211_bag/JD211_public_Release_1-4_UTM.xml",
            sha256="4793200ec5fea0b7afac2ebcf7672e6586c76b827e1c1b8e2e50e907ee5f2624",
            url=_github_raw(*_BAG, "examples/sample-data/NAVO_data/JD211_public_Release_1-4_UTM.xml"),
            description="ISO metadata of the JD211 BAG (resolution, corners)",
            licence="BSD-3-Clause repository",
            stated={},
        ),
        DataFile(
            name="gmt_data_w_nans",
            path="gmt_grids/data_w_nans.nc",
            sha256="89bceec2bfa260ad6f8e27f554de100253a3fc34c30a7b15f845f67800ea94ed",
            url=_github_raw(*_GMT, "cache/data_w_nans.nc"),
            description="Ship multibeam grid, South Pacific, seamounts and abyssal hills (GMT netCDF)",
            licence="LGPL-3.0 repository",
            stated={"resolution_deg": 0.001, "shape_rows_cols": [800, 1000], "depth_min_m": -4719.0, "depth_max_m": -4100.0,
                    "depth_precision_m": 1.0},
        ),
        DataFile(
            name="gmt_mb_par_surf",
            path="gmt_grids/mb.par.surf.1km.sq.nc",
            sha256="3735704bcff847f2946dfe2a8cba61a489bb818f95eddafb4a4c360ea3a75160",
            url=_github_raw(*_GMT, "cache/mb.par.surf.1km.sq.nc"),
            description="Multibeam-derived surface of GMT example 37, ridge flank and abyssal hills",
            licence="LGPL-3.0 repository",
            stated={"resolution_m": 1000.0, "shape_rows_cols": [160, 160], "depth_min_m": -5021.0, "depth_max_m": -2200.0,
                    "depth_precision_m": 1.0},
        ),
        DataFile(
            name="r2sonic_xtf",
            path="r2sonic_xtf/0009_150708_R2Testing_0001.xtf",
            sha256="c23b1398e11df03ec31e73bf9e4114418b6277ce5b8ae669315b221342b1974b",
            url=_github_raw(
                "CIDCO-dev/MBES-lib",
                "74f1eb5716b784de42d78bae7fc6ef17060a0264",
                "test/data/xtf/0009 - 150708_R2Testing - 0001.xtf",
            ),
            description="R2Sonic 2026 raw swath multibeam (XTF, BTH0 packets), San Francisco Bay",
            licence="MIT repository",
            stated={"pings": 923, "beams": 256},
        ),
        DataFile(
            name="noaa_em302_gsf",
            path="noaa_em302_gsf/0059_20181102_212138_EX1811_MB_EM302.gsf.mb121",
            sha256="95ab32893019c039fd4fb1edd43e135bc02b6f30c47fb418cadb919c1f9a9405",
            url=_github_raw(
                "UKHO/gsfpy",
                "9349fe9c6438bbac37c4ab4fefd376dc91c9bc85",
                "tests/0059_20181102_212138_EX1811_MB_EM302.gsf.mb121",
            ),
            description="NOAA Okeanos Explorer EM302 swath bathymetry (GSF), cruise EX1811",
            licence="MIT repository; NOAA data, public domain",
            stated={"pings": 50, "beams": 432},
        ),
        DataFile(
            name="belgica_em2040_all",
            path="belgica_em2040_all/0077_20221109_123655_Belgica.all",
            sha256="360b65e91a7526c7b98f456243b26c4d247ec9e6ae28b4ac78b75df035b7fd98",
            url=_github_raw(
                "themachinethatgoesping/echosounders",
                "a714a26e52ef98be75666b322643db88dadb0d94",
                "src/tests/unittest_data/kongsbergall/0077_20221109_123655_Belgica.all",
            ),
            description="Kongsberg EM2040 dual head (.all, XYZ88 datagrams), RV Belgica",
            licence="MPL-2.0 repository",
            stated={"pings": 9, "beams": 256},
        ),
    ]
}


def entry(name: str) -> DataFile:
    """The registry entry called ``name``; unknown names fail with the list of known ones."""
    try:
        return REGISTRY[name]
    except KeyError:
        raise DataError(f"no data file called {name!r} in the registry; known: {', '.join(REGISTRY)}") from None


def verify(path: Path, sha256: str) -> None:
    """Raise :class:`DataError` unless the file at ``path`` has the given sha256."""
    actual = pooch.file_hash(str(path), alg="sha256")
    if actual != sha256:
        raise DataError(
            f"{path} is corrupted or a different file: sha256 {actual}, expected {sha256}. "
            "Delete it (or fix the mirror) and fetch it again."
        )


def fetch(name: str) -> Path:
    """The local path of registry file ``name``, verified against its sha256.

    Raises
    ------
    DataError
        Unknown name, a corrupted copy, or no mirror and no network (the message names
        ``STUDYUTILS_DATA_MIRROR`` and the public address).
    """
    item = entry(name)
    mirror = paths.data_mirror()
    if mirror is not None:
        local = mirror / item.path
        if local.is_file():
            verify(local, item.sha256)
            return local
    target = paths.cache_dir() / item.path
    if target.is_file():
        verify(target, item.sha256)
        return target
    try:
        fetched = pooch.retrieve(
            url=item.url,
            known_hash=f"sha256:{item.sha256}",
            fname=target.name,
            path=target.parent,
            progressbar=False,
        )
    except ValueError as err:  # pooch's hash mismatch
        raise DataError(f"download of {name} from {item.url} does not match its sha256: {err}") from err
    except Exception as err:  # no network, HTTP error, ...
        where = f"{mirror} (no file {item.path} there)" if mirror else "not set"
        raise DataError(
            f"cannot get data file {name!r}: the mirror {paths.ENV_DATA_MIRROR} is {where}, and "
            f"the download from {item.url} failed ({type(err).__name__}: {err}). Either set "
            f"{paths.ENV_DATA_MIRROR} to a folder holding {item.path}, or download that address "
            f"into {target}."
        ) from err
    return Path(fetched)
