"""Sun position for scenes: pvlib's NREL solar position algorithm (SPA)."""

from __future__ import annotations

import datetime as _dt


def solar_position(utc: _dt.datetime, latitude_deg: float, longitude_deg: float, altitude_m: float = 0.0):
    """Sun (apparent zenith, azimuth) [deg] from pvlib's SPA (``method='nrel_numpy'``).

    The apparent zenith includes atmospheric refraction: it is where a camera
    sees the sun, and where the renderer puts it.

    Parameters
    ----------
    utc : datetime.datetime
        Time (naive datetimes are taken as UTC).
    latitude_deg, longitude_deg : float
        Site [deg].
    altitude_m : float
        Site altitude above sea level [m].

    Returns
    -------
    zenith_deg, azimuth_deg : float
        Apparent zenith angle and azimuth clockwise from north in [0, 360) [deg].

    References
    ----------
    Reda, I. and Andreas, A. (2004). Solar position algorithm for solar radiation
    applications. Solar Energy 76(5), 577-589. doi:10.1016/j.solener.2003.12.003
    """
    import pandas as pd  # noqa: PLC0415
    import pvlib  # noqa: PLC0415

    ts = pd.Timestamp(utc)
    ts = ts.tz_localize("UTC") if ts.tzinfo is None else ts.tz_convert("UTC")
    sp = pvlib.solarposition.get_solarposition(
        pd.DatetimeIndex([ts]), latitude_deg, longitude_deg, altitude=altitude_m, method="nrel_numpy"
    )
    return float(sp["apparent_zenith"].iloc[0]), float(sp["azimuth"].iloc[0]) % 360.0
