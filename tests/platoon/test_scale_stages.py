"""The staged simulation loop gives the numbers of the monolithic loop it replaced.

The reference sums below were recorded by running the monolithic ``simulate()`` of commit
da1c0c0 (``git show da1c0c0:platoon/simulate.py``, before the loop was split into stages) on
the modules of this branch (estimator of h-ekf 1c49a16, generated functions), same scenarios,
same seeds: ``(sum, sum of squares)`` of each recorded
variable over every time, platoon and agent (NaN skipped). The math of the stages is the math
of that loop, so they agree to rounding (rtol 1e-12).
"""
import numpy as np
import pytest
from numpy.testing import assert_allclose

from platoon.config import load_scenario
from platoon.monitors import monitors_for
from platoon.simulate import simulate

CASES = {
    "layers": ("layers", {"airspace.platoons": 3, "duration_s": 4.0}),
    "figure8-euler": ("figure8", {"duration_s": 4.0, "estimator.kind": "ekf",
                                  "estimator.prediction": "euler"}),
    "dynamic": ("dynamic-separation", {"duration_s": 4.0}),
    "gps-gap-oc": ("gps-gap", {"duration_s": 4.0, "estimator.kind": "oc-ekf"}),
    "fleet-scope": ("layers", {"airspace.platoons": 3, "duration_s": 3.0, "estimator.scope": "fleet"}),
}

REFERENCE = {
    "layers": {
        "x_true": (-10663978.934948323, 84673190642.08461),
        "x_est": (-10663773.372856611, 84669661982.8062),
        "variance_px": (580.4182369958137, 449.65630986234095),
        "covariance_pxpy": (-4.221917105086126, 4.4174647708907875),
        "nees_xy": (1919.8945170818638, 6227.337419175001),
        "v_cmd": (32229.718300754153, 962036.7199307107),
        "omega_cmd": (1.2358422192596286, 2.82505786389949),
        "r_d": (6150.0, 307500.0),
        "nis": (1244.923586449126, 134422.27032857854),
        "separation": (49078.62015570643, 2448536.9057651116),
    },
    "figure8-euler": {
        "x_true": (-31003.250372384227, 17334786.235729314),
        "x_est": (-30855.4773361668, 17361763.201151777),
        "variance_px": (190.7555377364079, 140.67689383090845),
        "covariance_pxpy": (9.27054642582599, 0.5754803446679734),
        "nees_xy": (920.2163815886865, 4782.098481080428),
        "v_cmd": (10890.142582574907, 329736.2153426723),
        "omega_cmd": (-26.30559361572206, 35.17257441825336),
        "r_d": (2050.0, 102500.0),
        "nis": (261.2980597864427, 17429.838102820304),
        "separation": (16316.746976755541, 812464.4860468158),
    },
    "dynamic": {
        "x_true": (6480.613695655788, 7699769.277704626),
        "x_est": (6706.870991372089, 7729570.121608922),
        "variance_px": (209.48086319075986, 158.78441440937317),
        "covariance_pxpy": (-2.712660629696977, 6.0704765083612005),
        "nees_xy": (834.9756337558814, 3770.9921222813455),
        "v_cmd": (10847.15147820305, 326930.77509416256),
        "omega_cmd": (2.962381669638249, 9.224524105581086),
        "r_d": (1230.6427138146635, 36938.591705242885),
        "nis": (260.88970192958993, 17675.408210465983),
        "separation": (9871.185835954082, 297274.08877691),
    },
    "gps-gap-oc": {
        "x_true": (-34021.04450997154, 17508414.34373088),
        "x_est": (-34475.47241852556, 17534297.527614858),
        "variance_px": (214.36617128373288, 163.80849517388504),
        "covariance_pxpy": (-9.01101575420947, 7.583528711158432),
        "nees_xy": (473.7825508692281, 1035.019857383915),
        "v_cmd": (10738.035228442934, 320398.2549101296),
        "omega_cmd": (6.157832543585034, 0.6019871033266202),
        "r_d": (2050.0, 102500.0),
        "nis": (230.64120049474388, 13764.470151115202),
        "separation": (16373.99227365729, 817573.1523226007),
    },
    "fleet-scope": {
        "x_true": (-8077202.613352611, 64238735363.72982),
        "x_est": (-8077030.59670376, 64236141329.46342),
        "variance_px": (478.4757116979993, 398.2335882583718),
        "covariance_pxpy": (-1.9794446197938853, 2.1821207770827487),
        "nees_xy": (1351.9173246419023, 4115.531483237581),
        "v_cmd": (24211.012856926143, 723840.5128485926),
        "omega_cmd": (0.9552265732066947, 2.589871089690429),
        "r_d": (4650.0, 232500.0),
        "nis": (942.0199735821566, 297721.58744136296),
        "separation": (37109.63103265746, 1851410.6547021624),
    },
}


def _sums(result):
    ds = result.dataset
    out = {}
    for v in REFERENCE["layers"]:
        a = np.asarray(ds[v].values, float)
        out[v] = (float(np.nansum(a)), float(np.nansum(a * a)))
    return out


@pytest.mark.parametrize("case", sorted(CASES))
def test_staged_loop_reproduces_the_monolithic_loop(case):
    name, overrides = CASES[case]
    cfg = load_scenario(name, overrides=overrides)
    monitors = monitors_for(cfg) if cfg.airspace is not None else ()
    got = _sums(simulate(cfg, monitors=monitors))
    for var, (s, s2) in REFERENCE[case].items():
        assert_allclose(got[var], (s, s2), rtol=1e-12, atol=1e-12, err_msg=f"{case} {var}")
