"""Geometry estimators on fresh small renders: figures for the goals of the geometry work.

Renders (``synth.render.render_scene``) one two-station scene per projection
and representation: stations A and B 500 m apart east-west, three cumulus with
bases 500, 1500 and 3000 m above sea level, two frames 60 s apart with an 8 m/s
wind; images 256 px, sensor noise on. Then runs, with the true camera as the
calibration (so that only the geometry is measured) and the observation's
wind and GPS positions:

* one-camera cloud base (frames 0 and 1 of A, exact wind): far-outline sweep
  (default) and feature tracking;
* two-camera cloud base: sparse stereo and plane sweep (frame 0);
* cloud position (``centroid="far_edge"``, the default, and the footprint
  centroid) on the plane at the plane-sweep base vs the true centre
  (``centre_enu_m``: the middle of the cloud's horizontal extent, which the
  scorer uses), as a fraction of the range; and from both cameras
  (``georef.locate_clouds_pair``: rows ``georef_pair_rays``, the default
  triangulated centroid rays, and ``georef_pair_tangent``);
* cloud top: XOR exclusion and top-edge elevation, at the plane-sweep base;
* the default plane sweep is ``target="edge"`` (far outline, lower quartile of
  per-pixel heights); for comparison the previous ZNCC sweep over the cloud
  minus its near outline (``target="base"``), the sweep over whole clouds (``target="all"``), the median
  of tracked features (printed next to the lower-mode estimate), and the
  location at the TRUE base (a diagnostic of the geo-referencing alone; the
  truth is passed by this script, no estimator reads it).

Each estimate is associated with a true cloud through ``truth/frame_000.npz:cloud_id``
at its representative pixel. Prints one line per estimate and a summary.

Volume clouds: ``--rep volume`` (the default) renders them with the microphysical optics
(``render.cloud_optics = "microphysical"``: adiabatic liquid water with a fractal factor, Mie phase
function truncated at 10 deg, max_depth 64, OIDN denoise; ``synth/microphysics.py``), ``--rep
volume_bulk`` with the old bulk optics (extinction 0.04 m^-1, HG 0.85 through similarity g 0.5,
max_depth 32; render folders keep their old ``*_volume_*`` names). Both measured in one spell with
the same code (``--rep volume volume_bulk --clouds bench validation --random 8 --rows-json F``,
then ``--summarise F ...``; summary in ``bench/figures/bench_geometry_optics_summary.txt``), 256 px,
16 spp, noise, true cameras, ``clear_sky_fit``; median |relative error| [95 % bootstrap] (clouds),
signed median; heights in metres (est - truth: median [quartiles]):

================================  =================================  =================================
quantity                          bulk volume                        microphysical volume
================================  =================================  =================================
two-camera base, plane sweep      0.017 [0.012, 0.019] (116) +0.3 %  0.035 [0.031, 0.044] (116) +3.0 %
  in metres                       +4 [-25, +21] m                    +35 [-3, +63] m
two-camera base, sparse stereo    0.016 [0.012, 0.021] (110) -0.0 %  0.026 [0.023, 0.032] (95) +1.0 %
  matched points per cloud        11                                 8
one-camera base, exact wind       0.027 [0.020, 0.033] (118) -1.3 %  0.035 [0.029, 0.041] (119) +1.7 %
two-camera position / range       0.018 [0.016, 0.020] (120)         0.021 [0.019, 0.025] (120)
  (rays; intervals hold truth)    112 of 114                         110 of 115
cloud top, XOR (dome)             0.041 [0.033, 0.048] (116) +0.6 %  0.058 [0.047, 0.065] (116) +1.2 %
  in metres; within 15 %          +10 [-79, +78] m; 115 of 116       +42 [-74, +126] m; 107 of 116
================================  =================================  =================================

Per lens, plane sweep, equidistant / equisolid / orthographic / stereographic: bulk 1.5 / 1.5 /
1.8 / 1.7 %, microphysical 3.2 / 3.5 / 3.6 / 3.7 %. On the microphysical clouds the bases read
high: the visible base is where the optical depth builds up, above the geometric (truth) base, and
the soft, denoised outline gives fewer points to match. The bulk column re-measures the table
below with today's estimators (plane sweep 1.6 -> 1.7 %, one camera 2.0 -> 2.7 %, position 1.5 ->
1.8 %, top 3.6 -> 4.1 %: the code moved since, not the renders).

Everything from here on was measured on bulk volumes (now ``volume_bulk``).
Last measured on the generator's default cumulus (``base_rounding`` 0.5,
``synth.clouds.DEFAULT_BASE_ROUNDING``), segmented by the harness's ``clear_sky_fit``: the
bench, validation and random1-8 sets (``--clouds bench validation --random 8``), 256 px,
16 spp, noise, true cameras; median |relative error| [95 % bootstrap] (clouds):

================================  ==========================  ==========================
quantity                          surface                     volume
================================  ==========================  ==========================
two-camera base, plane sweep      0.006 [0.004, 0.007] (116)  0.016 [0.012, 0.019] (116)
two-camera base, sparse stereo    0.008 [0.007, 0.011] (117)  0.016 [0.013, 0.020] (113)
one-camera base, exact wind       0.019 [0.015, 0.025] (118)  0.020 [0.016, 0.027] (117)
two-camera position / range       0.011 [0.009, 0.013] (121)  0.015 [0.013, 0.017] (120)
  (rays, from the plan centroid)
cloud top, XOR (dome)             0.046 [0.037, 0.058] (118)  0.036 [0.030, 0.045] (117)
================================  ==========================  ==========================

Signed medians of the bases -0.4 % / -0.1 % (plane sweep); per lens, volume, plane sweep 1.3 %
(equidistant), 1.6 % (equisolid), 1.7 % (orthographic), 1.8 % (stereographic). The rays' 95 %
intervals hold the truth for 115 of 115 and 114 of 115 clouds; the top's for 115 of 118 and 116 of
117 (113 and 115 within 15 %). The one-camera base's worst cloud is the validation set's 500 m one,
11-20 % low through every lens on volume clouds: the far-outline quantile (0.05) was chosen on the
undercut edge.

Everything below was measured at ``base_rounding`` 1 (the undercut edge, the default before 0.5),
much of it with the estimators' default segmentation ``hyta`` and against the middle of the extent.

Measured (256 px, 16 spp, noise on, true cameras; median |relative error| over
4 projections x 3 clouds, surface / volume; "before" = the ZNCC sweep, feature
tracking and footprint centroid that were the defaults):

=============================  ==========================  ==========================
quantity                       bench clouds                validation clouds
=============================  ==========================  ==========================
two-camera base (plane_sweep)  0.119/0.104 -> 0.021/0.017  0.277/0.086 -> 0.027/0.032
one-camera base, exact wind    0.127/0.125 -> 0.032/0.043  0.082/0.113 -> 0.023/0.034
position / range (est. base)   0.077/0.112 -> 0.043/0.038  0.095/0.111 -> 0.021/0.031
=============================  ==========================  ==========================

(position "before" is the footprint centroid at the new base; at the old, too
high base it was 0.072/0.036 by compensation of two errors).

Sparse stereo (``cloud_base_stereo_sparse``): SIFT on the fisheye images
(``matcher="sift_raw"``, the earlier default) ran on 4 of 8 cases per cloud
set and scored 1 of 24 clouds (bench and validation alike). Matched on a
common horizontal plane (``matcher="lk"``, the default: outline corners tracked
both ways, spherical epipolar RANSAC, closest-point triangulation, 0.2
quantile of the far-outline heights) it runs on 8 of 8 and scores, median /
max |relative error|, surface | volume: bench 12/12 clouds 0.023/0.063 |
11/12 0.031/0.078; validation 10/12 0.023/0.065 | 11/12 0.073/0.112 (the
volume clouds' fuzzy outlines: 500 m bases 7-11 % high).

Grey-level (sub-pixel) outlines in the plane sweep (``subpixel=True``, quantile
0.25 -> 0.20) and far-edge centres and widths on the far outline's plane
(``outline_altitude_m``, which the harness now passes); same settings, surface
/ volume, this script's metric (relative to the base altitude above sea level):

==================================  ==========================  ==========================
quantity                            bench clouds                validation clouds
==================================  ==========================  ==========================
two-camera base (plane_sweep)       0.021/0.017 -> 0.012/0.020  0.027/0.032 -> 0.017/0.017
  worst cloud                       0.061/0.162 -> 0.030/0.128  0.044/0.084 -> 0.045/0.057
position / range (harness path)     0.043/0.038 -> 0.023/0.035  0.021/0.031 -> 0.025/0.033
==================================  ==========================  ==========================

("harness path": before, ``georef_centroid`` at the plane-sweep base; after,
``georef_far_outline_alt``.) Over all 48 clouds with the height above the
station as the reference: base 2.24 % -> 1.74 % (per projection, equidistant
1.9 -> 2.0, equisolid 1.4 -> 1.7, orthographic 3.0 -> 1.4, stereographic 2.4 ->
2.6 %), position 3.5 % -> 2.5 % (2.4-2.8 % per projection): the 2 % position
goal is not met, and the position got slightly worse on the validation clouds.
95 % intervals of ``locate_clouds``' records (plane-sweep sigma per cloud, true
cameras) covered the truth, before -> after the shape term
(``georef.SHAPE_SIGMA_*``, chosen on these 48 clouds): distance 35 -> 46,
east 32 -> 46, north 33 -> 46, eq. 2.4 width 9 -> 45, Feret width 13 -> 48 of
48. The worst base error (orthographic, volume, 3000 m: -13 %) came from a
broad lower tail of the per-pixel outline heights (a fifth of them 13-20 %
low), not from quantisation.

Far-outline sweep, two changes (``planesweep`` module notes): the other
station's plane had been put at the height plus the station altitude (heights
22 m low: -4.6 % at 500 m, hiding part of the outline's rise above the
base), and the quantile now takes only along-baseline pixels (outline normal
within 37 deg of the baseline; ``frontier_cos=0.8``, quantile 0.2 -> 0.05,
chosen on the bench clouds) with the outline-height spread in the sigma.
Height above the station as the reference, surface / volume, before -> after:

==================================  ==========================  ==========================
plane_sweep base                    bench clouds                validation clouds
==================================  ==========================  ==========================
median |rel. error|                 0.012/0.021 -> 0.030/0.021  0.018/0.018 -> 0.015/0.025
worst cloud                         0.031/0.129 -> 0.062/0.083  0.047/0.058 -> 0.032/0.095
95 % interval holds the truth       8/10 -> 9/11 of 12          8/11 -> 12/11 of 12
==================================  ==========================  ==========================

Over all 48 clouds 1.74 % -> 2.19 % (volume per projection, both sets:
equidistant 2.3 -> 4.2, equisolid 1.4 -> 3.0, orthographic 1.5 -> 1.6,
stereographic 2.6 -> 2.8 %; with the altitude fix alone, all pixels and
quantile 0.2: 3.3 % volume, 2.7 % surface, worst 12.5 %). The mean signed
error per base height and cloud set is now 0 to +5 % at every height (the
along-baseline outline is the rounded base edge, above the base); on the
volume clouds it was 0 to +3 % at 500-1500 m and -3 to -5 % at 3000 m. The
2 % goal per projection is not met. The
one-camera edge approach shares the sweep and the altitude fix: 3.0 % ->
4.5 % over the 48 clouds (its quantile 0.25 was chosen with the offset).
It now takes the along-baseline pixels too (the baseline direction is the
wind displacement; ``frontier_cos=0.8``, quantile 0.25 -> 0.05, chosen on
the bench clouds, outline spread in the sigma). Height above the station,
median |rel. error| (95 % intervals holding the truth), before -> after:
bench 0.055 (10/24) -> 0.042 (20/24), surface / volume 0.056/0.054 ->
0.044/0.039; validation 0.024 (17/23) -> 0.015 (21/23), surface / volume
0.028/0.019 -> 0.012/0.039 (worse on the validation volume clouds: the
fuzzy 500 m cloud, -6..-15 % with a 9-12 % outline spread, intervals
holding it); per projection over both sets, equidistant 5.5 -> 2.9,
equisolid 3.1 -> 3.8, orthographic 3.4 -> 2.7, stereographic 5.0 -> 3.9 %;
worst 10 -> 15 %. The along-baseline heights still sit +3 to +5 % high at
500-1500 m on the bench clouds (the rounded base edge). Feature tracking
(``approach="tracking"``) never calls the sweep: its figures did not move.
``elevation_trend=True`` (the outline height modelled as non-increasing
toward low elevations, taken at the arc's low-elevation end; off by
default): plane_sweep bench 0.027 -> 0.025, validation 0.018 -> 0.014
(surface / volume bench 0.030/0.021 -> 0.025/0.026), intervals 43 -> 42 of
48, mean signed error +2.9/+1.5 -> +2.6/+0.9 %; one camera bench 0.042 ->
0.039, validation 0.015 -> 0.015. The frontier arcs span only 2-8 deg of
elevation, so the trend removes little of the rise above the base corner.
The position and cloud-top figures above predate both changes; after them,
``georef_far_outline_alt`` (this script's metric, bench / validation) went
0.035/0.033 -> 0.038/0.047 (volume) and 0.023/0.025 -> 0.027/0.031 (surface).

Two-camera position (``georef.locate_clouds_pair``, ``georef_pair_tangent``;
same sweep): A's far-edge range and the bisectors of both stations' vertical
tangent planes (a ray's azimuth does not depend on its height), weighted least
squares with the ``SHAPE_SIGMA_*`` values as weights (no new parameter). The
bisectors triangulate the centre where the views differ (the 500 m bench
cloud: 59 deg) and fix the cross-track position elsewhere (6-16 deg).
|error| / range, median per projection (equidistant, equisolid, orthographic,
stereographic) / worst, one camera (``georef_far_outline_alt``) -> two:

=======================  ==============================  ==============================
position / range         bench clouds                    validation clouds
=======================  ==============================  ==============================
surface, one camera      0.030 0.027 0.028 0.024 / 0.052  0.025 0.029 0.034 0.045 / 0.140
surface, two cameras     0.019 0.018 0.020 0.018 / 0.027  0.017 0.023 0.032 0.041 / 0.134
volume, one camera       0.043 0.037 0.033 0.028 / 0.080  0.048 0.046 0.026 0.069 / 0.119
volume, two cameras      0.036 0.019 0.034 0.024 / 0.078  0.042 0.039 0.024 0.068 / 0.116
all 24, median           0.032 -> 0.020                  0.041 -> 0.037
within 2 % of the range  4 -> 12 of 24                   4 -> 7 of 24
=======================  ==============================  ==============================

95 % intervals of the records (plane-sweep sigma per cloud and the shape term,
true cameras), distance/east/north, one -> two cameras: bench 24/22/24 ->
24/24/24, validation 23/24/23 -> 23/22/23 of 24. The 2 % goal is still not
met: the along-track error (the far-edge model's ``far - width/2``) remains,
largest on the 500 m validation cloud (10-13 %: a base up to 5 % high, and an
eq. 2.4 width, which sets the offset from the far edge, 15-20 % short), which
the two cameras see only 16 deg apart.

Where the two-camera position error lies. The summary splits it along and
across the true line of sight (rows ``pos_along``, ``pos_across``, relative to
the range) and relates the along-track part to the plane-sweep base error of
the same cloud (Theil-Sen line, Spearman's rank correlation rho). Volume
clouds, the 10 sets (``--clouds bench validation --random 8``), 104 clouds:

===============  =========  ==========  ==============================  ==========
base_rounding    along |.|  across |.|  along vs base                   sweep base
===============  =========  ==========  ==============================  ==========
1 (the default)  3.2 %      1.4 %       0.23 x base - 0.3 %, rho 0.17   4.0 %
0.5              4.1 %      1.4 %       0.33 x base + 1.0 %, rho 0.20   2.1 %
===============  =========  ==========  ==============================  ==========

The error is along the line of sight, and hardly follows the base: a flatter
lower edge brings the sweep's base to 2.1 % but not the position (4.6 %). With
the true plan view's far edge and cross-track width, the far-edge model
itself (``far - width/2``) is within 1.1 % (base_rounding 0.5) and 1.2 % (1)
of the range on the median cloud (30 clouds each, 18 and 19 within 2 %,
``--far-edge-floor``): the rest comes from the far edge and width as the
image outlines give them (the far outline lies on the cloud's bulge, at a
height the base does not give).

The default two-camera position (row ``georef_pair_rays``) triangulates the
two views' silhouette-centroid rays instead, and uses neither the base nor
the far edge. Positions are scored against the centroid of the true cloud's
plan view (``centroid_enu_m``, the scorer's truth; :func:`plan_centroids` for
renders from before it was recorded); row ``georef_pair_rays_vs_extent``
scores the same centres against the middle of the cloud's extent
(``centre_enu_m``). Median |error| / range [95 % bootstrap interval], 10 sets,
surface / volume clouds, with the harness's segmentation (``clear_sky_fit``,
the default here) and with ``--segmentation hyta`` (the estimators' own
default):

============================  ===================================  ===================================
row                           clear_sky_fit (120 / 120 clouds)     hyta (118 / 108 clouds)
============================  ===================================  ===================================
georef_pair_rays              1.3 % [1.0, 1.7] / 1.2 % [1.0, 1.6]  1.8 % [1.6, 2.0] / 2.0 % [1.7, 2.5]
georef_pair_rays_vs_extent    2.1 % / 2.1 %                        2.4 % / 2.6 %
georef_pair_tangent           3.0 % / 3.4 %                        2.9 % / 3.6 %
georef_centroid (one camera)  3.1 % / 3.7 %                        3.6 % / 4.7 %
============================  ===================================  ===================================

Along the line of sight 1.0 % / 1.2 %, across it 0.4 % / 0.6 %
(clear_sky_fit). Where a view's circumsolar disc or zenith limit cuts a cloud
the rays keep the part both views segment; with ``hyta`` and its 20 deg sun
disc, on the 9 volume clouds cut, the median falls from 7.0 to 5.3 % (3.9 %
when only the triangulated point's plane is used, which does worse on a cloud
cut at its bottom by the zenith limit: tests/geometry).
Their 95 % intervals (the ``RAY_SIGMA_*`` shape terms, chosen with ``hyta``
on the bench, validation and random1-4 sets, and the trimmed fraction) hold
the truth for 114 of 114 surface and 115 of 115 volume clouds that both
cameras see with ``clear_sky_fit`` (conservative there), 112 of 113 and 93 of
96 with ``hyta``; the clouds the second camera does not see keep their
one-camera location, in the row's medians too.

Cloud top (at the plane-sweep base; median / max |relative error| of the top,
intervals holding the truth of clouds measured; bench clouds | validation clouds):

=================================  ===========================  ===========================
method                             volume                       surface
=================================  ===========================  ===========================
XOR, thesis P2-P3 (``"thesis"``)   0.156/0.209 4/11 | 0.175/    0.135/0.153 7/12 | 0.168/
                                   0.225 2/8                    0.204 3/8
XOR, dome (``xor_exclusion``)      0.052/0.177 12/12 | 0.028/   0.024/0.087 12/12 | 0.030/
                                   0.083 12/12                  0.115 12/12
direct elevation, plain            0.027/0.090 7/12 | 0.066/    0.031/0.094 4/12 | 0.119/
                                   0.158 2/12                   0.191 1/12
direct elevation, dome             0.075/0.197 11/12 | 0.038/   0.024/0.080 12/12 | 0.090/
                                   0.120 12/12                  0.149 12/12
=================================  ===========================  ===========================

The thesis reading fails (no side left) where both cameras see the same
side. The one dome XOR top over 15 % (orthographic, 3000 m: -0.177) sits on a
base 13 % low; its interval (with the base sigma) holds the truth. After the
sweep's altitude fix and along-baseline pixels (and the two-camera location,
which the cloud top does not use), the dome XOR top is, median / max, bench
clouds surface 0.026/0.086 and volume 0.046/0.086, validation clouds surface
0.043/0.124 and volume 0.026/0.172, every interval holding the truth (48/48);
one cloud of 48 is over 15 %.

At 512 px (``--size 512``; same clouds and settings; median |relative error|,
surface / volume, bench clouds | validation clouds): plane sweep 0.029/0.042 |
0.014/0.032; one camera (edge) 0.045/0.054 | 0.016/0.018; sparse stereo
0.028/0.034 | 0.027/0.035; two-camera position / range 0.019/0.027 |
0.013/0.041; XOR top 0.019/0.031 | 0.043/0.019, every interval holding the
truth. Finer pixels do not bring the base closer: every bench surface cloud
reads +2.0 to +5.3 % high, the rise of the rounded lower edge above the flat
base at the frontier points (``bench/bench_frontier.py``: +0.5 to +4.5 % on
these clouds); at 256 px pixel-scale outline errors offset part of that rise,
so the 256 px medians flatter the method. The one-camera base exceeds its 5 %
goal on the bench volume clouds at 512 px. A 2 % two-camera base needs a cue
from the base itself (texture, which these renders' bases lack) or a model of
the edge's rounding.

Surface clouds with a patterned skin (``--texture 0.3``: ``render.cloud_texture``,
reflectance x (1 + 0.3 p), p in [-1, 1] at 20-160 m; 256 px; median |relative
error|, uniform -> patterned skin, bench clouds | validation clouds): plane
sweep 0.030 -> 0.030 | 0.015 -> 0.016; ZNCC sweep over the cloud minus its
near outline (``target="base"``) 0.119 -> 0.045 | 0.277 -> 0.047; sparse stereo
0.023 -> 0.019 | 0.023 -> 0.026; one camera 0.043 -> 0.043 | 0.011 -> 0.013;
two-camera position 0.019 -> 0.021 | 0.027 -> 0.026. The texture lets the ZNCC
sweep see the cloud, but its plane still averages the sides with the base.

The cloud's lower edge (``--base-rounding R``, ``synth.clouds.cloud_shape``; 1 is the
generator's undercut, rounded edge, 0 sides meeting the flat base at right angles; all figures
above are at 1). Median |relative error| over 12 clouds, 256 px, bench clouds | validation clouds,
surface / volume, rounding 1 -> 0.5: plane sweep 0.030/0.020 -> 0.010/0.028 | 0.015/0.024 ->
0.005/0.020; one camera (edge) 0.043/0.037 -> 0.010/0.028 | 0.011/0.037 -> 0.038/0.030; sparse
stereo 0.023/0.031 -> 0.015/0.036 | 0.023/0.073 -> 0.012/0.018; two-camera position / range
0.019/0.026 -> 0.019/0.027 | 0.027/0.040 -> 0.025/0.031. Volume clouds at rounding 0: plane sweep
0.080 | 0.022 (11 of 12 bench clouds low, down to -16 %), sparse stereo 0.039 | 0.010, position 0.037 |
0.030. The sweep's along-baseline quantile (0.05) was chosen on the rounded edge, whose outline
lies above the base; on a square edge the same quantile takes the low tail of the outline heights
(``bench/bench_base_shape.py`` sweeps the quantile against the rounding).

Random cloud sets (``--random N``, :func:`random_clouds`: three cumulus per set, bases 500-3000 m,
placed and shaped at random; no parameter was chosen on them). The summary gives each median with its
95 % bootstrap interval over the clouds. With the bench and validation sets and 8 random sets (30 clouds
per lens and representation; some are not detected or not matched to a true cloud: the count in
brackets), 256 px, 16 spp, noise, true cameras, median |relative error| (base: of the height above the
station; position: of the horizontal range; top: of the top altitude):

================================  ==========================  ==========================
quantity                          surface                     volume
================================  ==========================  ==========================
two-camera base, plane sweep      0.027 [0.022, 0.032] (114)  0.041 [0.032, 0.047] (104)
two-camera base, sparse stereo    0.024 [0.018, 0.029] (108)  0.043 [0.031, 0.049] (95)
one-camera base, exact wind       0.030 [0.023, 0.035] (112)  0.044 [0.039, 0.048] (102)
two-camera position / range       0.028 [0.024, 0.038] (118)  0.040 [0.034, 0.049] (108)
cloud top, XOR (dome)             0.045 [0.037, 0.072] (116)  0.040 [0.031, 0.049] (105)
================================  ==========================  ==========================

On the random sets alone the plane sweep reads 0.028 [0.024, 0.035] (surface, 90) and 0.045
[0.035, 0.056] (volume, 80): the 24 clouds of the bench and validation sets (0.020 and 0.025 on
volume clouds) flattered it, and the bench set is where its quantile was chosen. The errors are
mostly high (signed median +2.6 % surface, +2.9 % volume) and alike within a cloud across the four
lenses (one random set's volume clouds +4 to +9 % on every lens): the shape of each cloud's rounded
lower edge sets them (``bench/bench_frontier.py``). Per lens, volume: 3.6-4.5 %. Cloud top: 107 of
116 (surface) and 103 of 105 (volume) within 15 %, the intervals holding the truth for 113 and 104.
The thesis's XOR reading finds no cloud side on 19 and 18 clouds. The 80 cases took 20 min on two
cores (63 of them rendered, 6.5 s each; the estimators about 10 s per case).

Usage: ``python bench/bench_geometry.py [--out DIR] [--spp N] [--size PX] [--proj P ...] [--rep surface volume
volume_bulk] [--clouds SET ...] [--random N] [--texture C] [--base-rounding R] [--rows-json FILE]``, ``--summarise
FILE ...`` (``--clouds``: ``bench``, ``validation``
or ``random<seed>``; ``--random N`` adds ``random1`` ... ``randomN``; ``--texture``: ``render.cloud_texture``
of the surface clouds; ``--base-rounding``: the clouds' ``base_rounding``)
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import pathlib
import re
import sys
import tempfile
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from allsky_core import Camera  # noqa: E402
from allsky_core.geometry import (  # noqa: E402
    cloud_base_one_camera,
    cloud_base_plane_sweep,
    cloud_base_stereo_sparse,
    cloud_top_direct,
    cloud_top_xor,
    locate_clouds,
)
from allsky_core.geometry.georef import locate_clouds_pair  # noqa: E402
from allsky_core.geometry import DEFAULT_SEGMENTATION  # noqa: E402
from synth.clouds import DEFAULT_BASE_ROUNDING  # noqa: E402
from allsky_core.pipeline import EstimateOptions  # noqa: E402
from synth.harness.report import median_interval  # noqa: E402
from allsky_core.io import read_image  # noqa: E402

CLOUDS = [
    {"type": "cumulus", "centre_enu_m": [250.0, 450.0], "base_altitude_m": 500.0, "top_altitude_m": 800.0, "width_m": 300.0, "seed": 1},
    {"type": "cumulus", "centre_enu_m": [-900.0, -700.0], "base_altitude_m": 1500.0, "top_altitude_m": 2300.0, "width_m": 800.0, "seed": 2},
    {"type": "cumulus", "centre_enu_m": [-1900.0, 1300.0], "base_altitude_m": 3000.0, "top_altitude_m": 3800.0, "width_m": 1200.0, "seed": 3},
]


#: A second cloud set (other shapes, places and azimuths) that no parameter was chosen on.
CLOUDS_VALIDATION = [
    {"type": "cumulus", "centre_enu_m": [-400.0, 250.0], "base_altitude_m": 500.0, "top_altitude_m": 850.0, "width_m": 350.0, "seed": 14},
    {"type": "cumulus", "centre_enu_m": [1200.0, 600.0], "base_altitude_m": 1500.0, "top_altitude_m": 2200.0, "width_m": 700.0, "seed": 15},
    {"type": "cumulus", "centre_enu_m": [-1800.0, -1200.0], "base_altitude_m": 3000.0, "top_altitude_m": 3900.0, "width_m": 1100.0, "seed": 16},
]


def random_clouds(seed: int) -> list[dict]:
    """Three cumulus drawn at random (a cloud set no parameter was chosen on), reproducible from ``seed``.

    Bases log-uniform over the issue's 500-3000 m, widths 0.35-0.7 of the base height (at most 1200 m),
    thicknesses 0.65-1.0 of the width; centres 15-55 deg from the zenith of both stations of
    :func:`scene_dict` (A at the origin, B 500 m east), at azimuths 120 deg apart (plus +-25 deg) so that the clouds stay apart in
    the images and inside the sweeps' 70 deg maps, neither station under a cloud (centre farther than
    0.6 widths) and the centre more than 30 deg from the sun of the scene (the estimators mask a 20 deg
    circumsolar disc).
    """
    from allsky_core.calibration.sun import sun_direction_enu

    d0 = scene_dict("equidistant", "surface", 64, 1, clouds=[])
    site, stations = d0["site"], [np.asarray(st["enu_m"][:2], float) for st in d0["stations"]]
    sun = sun_direction_enu(d0["time"]["times"][0], site["latitude_deg"], site["longitude_deg"], site["altitude_m"])
    rng = np.random.default_rng(seed)
    az0 = rng.uniform(0.0, 360.0)
    out = []
    for k in range(3):
        while True:  # a draw that breaks a rule is drawn again (base and width too: a low cloud may not fit)
            base = float(np.exp(rng.uniform(np.log(500.0), np.log(3000.0))))
            width = float(min(1200.0, base * rng.uniform(0.35, 0.7)))
            thick = width * rng.uniform(0.65, 1.0)
            h = base - site["altitude_m"]  # above the site
            az = math.radians(az0 + 120.0 * k + rng.uniform(-25.0, 25.0))
            d = h * math.tan(math.radians(rng.uniform(15.0, 55.0)))
            e, n = d * math.sin(az), d * math.cos(az)
            to_sun = math.degrees(math.acos(float(np.dot(sun, np.array([e, n, h]) / math.hypot(d, h)))))
            ranges = [math.hypot(e - st[0], n - st[1]) for st in stations]
            if (math.degrees(math.atan2(max(ranges), h)) <= 55.0 and min(ranges) > 0.6 * width
                    and to_sun > 30.0):
                break
        out.append({"type": "cumulus", "centre_enu_m": [round(e, 1), round(n, 1)], "base_altitude_m": round(base, 1),
                    "top_altitude_m": round(base + thick, 1), "width_m": round(width, 1),
                    "seed": int(rng.integers(100, 10_000))})
    return out


def cloud_set(name: str) -> list[dict]:
    """The clouds of a named set: ``bench``, ``validation`` or ``random<seed>`` (:func:`random_clouds`)."""
    if name == "bench":
        return CLOUDS
    if name == "validation":
        return CLOUDS_VALIDATION
    if name.startswith("random") and name[6:].isdigit():
        return random_clouds(int(name[6:]))
    raise ValueError(f"cloud set: expected 'bench', 'validation' or 'random<seed>', got {name!r}")


#: ``--rep`` names: ``volume`` is the microphysical volume (``render.cloud_optics = "microphysical"``,
#: Mie phase function truncated at 10 deg, max_depth 64, OIDN denoise), the benchmark's default volume;
#: ``volume_bulk`` the old bulk volume (extinction 0.04 m^-1, HG g 0.85 through similarity g 0.5,
#: max_depth 32), whose renders keep their old folder names (``*_volume_*``).
VOLUME_VARIANTS = {"volume": ("volume", "microphysical"), "volume_bulk": ("volume", "bulk")}
#: folder-name part of each representation
CASE_NAMES = {"volume": "volumemp", "volume_bulk": "volume"}


def scene_dict(projection, representation, size, spp, noise=True, clouds=None, texture=0.0,
               base_rounding=DEFAULT_BASE_ROUNDING):
    from synth.scene import read_scene_dict

    d, _ = read_scene_dict("test_pair")
    d = copy.deepcopy(d)
    rep, optics = VOLUME_VARIANTS.get(representation, (representation, None))
    d["name"] = f"bench_geometry_{projection}_{representation}"
    d["time"] = {"times": ["2026-06-21T11:00:00Z", "2026-06-21T11:01:00Z"]}
    d["clouds"] = copy.deepcopy(CLOUDS if clouds is None else clouds)
    for c in d["clouds"]:
        c["base_rounding"] = float(base_rounding)
    d["render"].update({"representation": rep, "spp": spp, "max_depth": 4 if rep == "surface" else 32,
                        "cloud_texture": float(texture)})
    if optics == "microphysical":  # scenes/microphysical.toml's optics: Mie truncated at 10 deg, 64 orders, OIDN
        d["render"].update({"cloud_optics": "microphysical", "max_depth": 64, "denoise": True,
                            "microphysics": {"peak_truncation_deg": 10.0}})
    for i, st in enumerate(d["stations"]):
        st["camera"].update({"projection": projection, "size": size,
                             "fov_deg": 180.0 if projection == "orthographic" else 190.0})
        st["sensor"] = {"noise": bool(noise), "noise_seed": 11 + i}
    return d


def case_dir(out, projection, representation, size, spp, *, noise=True, clouds="bench", texture=0.0,
             base_rounding=DEFAULT_BASE_ROUNDING):
    """The render folder of one case under ``out``, rendered (:func:`scene_dict`) when it is missing.

    Its name always carries the rounding (``_br0.5``), so a cache made under another default is not
    taken for this one.
    """
    out = pathlib.Path(out)
    suffix = {"bench": "", "validation": "_val"}.get(clouds, f"_{clouds}")
    rd = out / (f"{projection}_{CASE_NAMES.get(representation, representation)}_{size}_{spp}{'' if noise else '_nonoise'}"
                f"{suffix}{f'_tex{texture:g}' if texture else ''}_br{base_rounding:g}")
    if not (rd / "B" / "observation.json").exists():
        from synth.render import render_scene
        from synth.scene import load_scene

        t = time.perf_counter()
        render_scene(load_scene(scene_dict(projection, representation, size, spp, noise,
                                           cloud_set(clouds), texture,
                                           base_rounding)), rd, progress=False)
        print(f"rendered {rd.name} in {time.perf_counter() - t:.0f} s", flush=True)
    return rd


def load_station(rd, st, frame=0):
    obs = json.loads((rd / st / "observation.json").read_text())
    tr = json.loads((rd / st / "truth" / "truth.json").read_text())
    img = read_image(rd / st / obs["frames"][frame]["image"])
    npz = np.load(rd / st / "truth" / f"frame_{frame:03d}.npz")
    return obs, tr, img, npz


def truth_of(npz, tr, pixel, frame=0):
    if pixel is None:
        return None
    u, v = pixel
    k = int(npz["cloud_id"][int(round(v)), int(round(u))])
    for c in tr["frames"][frame]["clouds"]:
        if c["id"] == k:
            return c
    return None


def base_errors(runs, rd, npz, truth, below_m=0.0):
    """Signed relative errors of every run's per-cloud bases, ``(estimate - true base) / (true base - below_m)``.

    ``runs`` maps a name to a callable returning a ``CloudBaseResult`` of station A's frame 0 (``npz``
    and ``truth`` its truth, :func:`load_station`); a run that raises is reported and gives no errors.
    Returns ``{name: [error, ...]}``.
    """
    out = {}
    for name, fn in runs.items():
        try:
            r = fn()
        except Exception as e:  # report, do not hide
            print(f"  {pathlib.Path(rd).name}: {name} failed: {type(e).__name__}: {e}", flush=True)
            out[name] = []
            continue
        rel = []
        for c in r.clouds:
            tc = truth_of(npz, truth, c.pixel)
            if tc is not None:
                rel.append((c.altitude_m - tc["base_altitude_m"]) / (tc["base_altitude_m"] - below_m))
        out[name] = rel
    return out


def plan_centroids(rd) -> dict:
    """Centroid (east, north) of every true cloud's plan view in frame 0, by id, from the scene of ``rd`` [m].

    For renders whose truth predates ``centroid_enu_m`` (:meth:`synth.clouds.CloudGeometry.plan_centroid_m`).
    """
    import tomllib  # noqa: PLC0415

    from synth.render import build_cloud_geometry, resolve_clouds  # noqa: PLC0415
    from synth.scene import load_scene  # noqa: PLC0415

    scene = load_scene(tomllib.loads((pathlib.Path(rd) / "scene.toml").read_text()))
    return {g.id: np.array(g.plan_centroid_m) for g in build_cloud_geometry(scene, resolve_clouds(scene))}


def far_edge_floor(sets, base_rounding=DEFAULT_BASE_ROUNDING):
    """Error of the far-edge centre model with exact inputs, relative to the range from station A [-].

    For every cloud of the sets, the true mesh's plan view seen from A: its far edge along the line
    of sight to the true centre, and its extent across it (the width); the model puts the centre
    half a width in from the far edge. No render: this is the model's own error on the cloud shapes.
    """
    from synth.render import build_cloud_geometry, resolve_clouds
    from synth.scene import load_scene

    errs = []
    for name in sets:
        scene = load_scene(scene_dict("equidistant", "volume", 64, 1, clouds=cloud_set(name),
                                      base_rounding=base_rounding))
        st = scene.station_enu_m(scene.station("A"))[:2]
        for g in build_cloud_geometry(scene, resolve_clouds(scene)):
            v = np.asarray(g.mesh.vertices)[:, :2] - st
            c = np.array(g.plan_centroid_m) - st  # the scorer's location truth
            rng = float(np.linalg.norm(c))
            r_hat = c / rng
            along, across = v @ r_hat, v @ [-r_hat[1], r_hat[0]]
            errs.append((along.max() - (across.max() - across.min()) / 2 - rng) / rng)
    return np.asarray(errs)


def run_case(rd, rows, tag, links=None, *, segmentation):
    """Run every estimator on one render directory; per-estimate rows into ``rows``.

    ``links``, when given, collects ``(base error, along-track error, across-track error)`` of
    every cloud located by both cameras (rows ``georef_pair_tangent`` and ``georef_pair_rays``),
    each relative (to the height above the station, and to the range), keyed by the
    representation and the row: the link between the position and the plane-sweep base.
    """
    oa, ta, ia, na = load_station(rd, "A")
    ob, tb, ib, nb = load_station(rd, "B")
    _, _, ia1, _ = load_station(rd, "A", 1)
    ca, cb = Camera.from_dict(ta["camera"]), Camera.from_dict(tb["camera"])
    pa, pb = oa["position"], ob["position"]

    def add(method, quantity, est, truth, extra=""):
        rel = (est - truth) / truth if truth else float("nan")
        rows.append((tag, method, quantity, est, truth, rel, extra))
        print(f"{tag:28s} {method:22s} {quantity:10s} est {est:9.1f} truth {truth:9.1f} rel {rel:+.3f} {extra}", flush=True)

    def bases(method, fn):
        t = time.perf_counter()
        try:
            r = fn()
        except Exception as e:  # report, do not hide
            print(f"{tag:28s} {method:22s} FAILED {type(e).__name__}: {e}", flush=True)
            rows.append((tag, method, "base", float("nan"), float("nan"), float("nan"), f"failed {type(e).__name__}"))
            return None
        dt = time.perf_counter() - t
        for c in r.clouds:
            tc = truth_of(na, ta, c.pixel)
            if tc is None:
                continue
            med = c.diagnostics.get("median_height_m")
            extra = f" median-of-features {med + c.altitude_m - c.height_m:.0f}" if med is not None else ""
            add(method, "base", c.altitude_m, tc["base_altitude_m"], f"sigma {c.sigma_m:.0f} n {c.n_points} {dt:.1f}s{extra}")
        return r

    wind = oa["wind"]
    utc = oa["frames"][0]["utc"]
    sg = {"segmentation": segmentation}
    bases("one_camera_edge", lambda: cloud_base_one_camera(
        ia, ia1, ca, 60.0, wind["speed_mps"], wind["direction_deg"], station_altitude_m=pa["altitude_m"],
        utc=utc, **sg, position=pa))
    bases("one_camera_tracking", lambda: cloud_base_one_camera(
        ia, ia1, ca, 60.0, wind["speed_mps"], wind["direction_deg"], station_altitude_m=pa["altitude_m"],
        utc=utc, **sg, position=pa, approach="tracking"))
    bases("stereo_sparse", lambda: cloud_base_stereo_sparse(ia, ib, ca, cb, pa, pb, utc=utc, **sg))
    bases("plane_sweep_all", lambda: cloud_base_plane_sweep([ia, ib], [ca, cb], [pa, pb], utc=utc, **sg, target="all"))
    bases("plane_sweep_zncc_base", lambda: cloud_base_plane_sweep([ia, ib], [ca, cb], [pa, pb], utc=utc, **sg, target="base"))
    sw = bases("plane_sweep", lambda: cloud_base_plane_sweep([ia, ib], [ca, cb], [pa, pb], utc=utc, **sg))
    if sw is None:
        return
    alts = {c.cloud: c.altitude_m for c in sw.clouds}
    alts["scene"] = sw.altitude_m

    # the sweep's signed base error per true cloud, relative to the height above the station
    sweep_rel = {}
    for c in sw.clouds:
        tc = truth_of(na, ta, c.pixel)
        if tc is not None:
            sweep_rel[tc["id"]] = (c.altitude_m - tc["base_altitude_m"]) / (tc["base_altitude_m"] - pa["altitude_m"])

    plan = {}

    def true_location(tc):
        """The scorer's location truth of a true cloud, the plan-view centroid, relative to station A [m]."""
        if "centroid_enu_m" in tc:
            c = np.array(tc["centroid_enu_m"][:2])
        else:  # a render from before the truth recorded it
            if not plan:
                plan.update(plan_centroids(rd))
            c = plan[tc["id"]] + np.array(tc["displacement_m"][:2])
        return c - np.array(ta["position_enu_m"][:2])

    def score_position(L, key, label, widths=False, note=""):
        """Position error of a located cloud against its true location (rows + print); its truth, or None."""
        tc = truth_of(na, ta, L.pixel)
        if tc is None:
            return None
        true_c = true_location(tc)
        d = L.centroid_enu_m[:2] - true_c
        err = float(np.linalg.norm(d))
        rng = float(np.linalg.norm(true_c))
        rows.append((tag, key, "position", err, rng, err / max(rng, 1e-9), note))
        if key in ("georef_pair_tangent", "georef_pair_rays"):
            # split along / across the true line of sight: which part of the error is the range
            r_hat = true_c / max(rng, 1e-9)
            along, across = float(d @ r_hat) / rng, float(d @ [-r_hat[1], r_hat[0]]) / rng
            if key == "georef_pair_rays" and L.diagnostics.get("centroid") == "pair_rays":
                # the 95 % interval of the centre along and across the line of sight (its shape terms)
                inside = (abs(along) * rng <= 1.96 * L.sigma_shape_along_m
                          and abs(across) * rng <= 1.96 * L.sigma_shape_across_m)
                rows.append((tag, key, "pos_interval", 0.0, 0.0, 0.0, f"interval contains truth: {inside}"))
            rows.append((tag, key, "pos_along", along * rng, rng, along, ""))
            rows.append((tag, key, "pos_across", across * rng, rng, across, ""))
            if links is not None and tc["id"] in sweep_rel:
                links.setdefault((tag.split("/")[1], key), []).append((sweep_rel[tc["id"]], along, across))
        extra = (f"  zenith {L.zenith_deg:.0f} deg  width eq24 {L.width_eq24_m:.0f} feret {L.width_feret_m:.0f} "
                 f"true {tc['width_m']:.0f}") if widths else ""
        print(f"{tag:28s} {label:22s} position   err {err:7.1f} m of range {rng:7.1f} m = {err / max(rng, 1e-9):.3f}{extra}",
              flush=True)
        return tc

    try:
        locs = locate_clouds(ia, ca, alts, pa, utc=utc, **sg)
        outl = {c.cloud: c.diagnostics["median_height_m"] + pa["altitude_m"] for c in sw.clouds
                if "median_height_m" in c.diagnostics}
        for L in locate_clouds(ia, ca, alts, pa, utc=utc, **sg, outline_altitude_m=outl):
            score_position(L, "georef_far_outline_alt", "georef_far_outline_alt")
        for L in locate_clouds(ia, ca, alts, pa, utc=utc, **sg, centroid="footprint"):
            score_position(L, "georef_footprint", "georef_footprint")
        # two cameras: far-edge range and both stations' tangent-plane bisectors (georef.locate_clouds_pair)
        for L in locate_clouds_pair([ia, ib], [ca, cb], alts, [pa, pb], utc=utc, **sg, outline_altitude_m=outl,
                                    centre="tangent"):
            score_position(L, "georef_pair_tangent", "georef_pair_tangent",
                           note=f"view angle {L.diagnostics.get('view_angle_deg') or float('nan'):.0f}")
        # two cameras, the default: the triangulated centroid rays
        for L in locate_clouds_pair([ia, ib], [ca, cb], alts, [pa, pb], utc=utc, **sg, outline_altitude_m=outl):
            tc = score_position(L, "georef_pair_rays", "georef_pair_rays",
                                note=f"ray angle {L.diagnostics.get('ray_angle_deg') or float('nan'):.0f}")
            if tc is not None:
                # the same centre against the middle of the cloud's extent (the truth until it had a centroid)
                ce = np.array(tc["centre_enu_m"][:2]) - np.array(ta["position_enu_m"][:2])
                err, rng = float(np.linalg.norm(L.centroid_enu_m[:2] - ce)), float(np.linalg.norm(ce))
                rows.append((tag, "georef_pair_rays_vs_extent", "position", err, rng, err / max(rng, 1e-9), ""))
    except Exception as e:
        print(f"{tag:28s} location FAILED {type(e).__name__}: {e}")
        return
    # Diagnostic of the geo-referencing alone: the same clouds located at their TRUE base
    # (truth given to the bench's call, never read by an estimator).
    true_alts = {}
    for lab in alts:
        if lab == "scene":
            continue
        c = next((c for c in sw.clouds if c.cloud == lab), None)
        tc = truth_of(na, ta, c.pixel) if c is not None else None
        if tc is not None:
            true_alts[lab] = tc["base_altitude_m"]
    if true_alts:
        for L in locate_clouds(ia, ca, true_alts, pa, utc=utc, **sg):
            score_position(L, "georef_centroid_truebase", "georef_at_true_base", widths=True)
    for L in locs:
        tc = score_position(L, "georef_centroid", "georef_centroid", widths=True, note=f"zenith {L.zenith_deg:.0f}")
        if tc is None:
            continue
        sig_b = next((c.sigma_m for c in sw.clouds if c.cloud == L.cloud), sw.sigma_m)
        for method, fn in (
            ("xor_exclusion", lambda: cloud_top_xor(ia, ib, ca, cb, pa, pb, L.diagnostics["cloud_base_altitude_m"], L.pixel,
                                                    utc=utc, **sg, geometry="dome", cloud_base_sigma_m=sig_b)),
            ("xor_exclusion_thesis", lambda: cloud_top_xor(ia, ib, ca, cb, pa, pb, L.diagnostics["cloud_base_altitude_m"],
                                                           L.pixel, utc=utc, **sg, geometry="thesis")),
            ("direct_elevation", lambda: cloud_top_direct(ia, ca, pa, L.pixel, L.distance_m, utc=utc, **sg,
                                                          cloud_base_altitude_m=L.diagnostics["cloud_base_altitude_m"],
                                                          half_width_m=0.5 * L.width_eq24_m)),
            ("direct_elevation_plain", lambda: cloud_top_direct(ia, ca, pa, L.pixel, L.distance_m, utc=utc, **sg)),
        ):
            try:
                r = fn()
            except Exception as e:
                print(f"{tag:28s} {method:22s} top FAILED {type(e).__name__}: {e}")
                rows.append((tag, method, "top", float("nan"), tc["top_altitude_m"], float("nan"), "failed"))
                continue
            inside = r.interval_m[0] <= tc["top_altitude_m"] <= r.interval_m[1]
            add(method, "top", r.top_altitude_m, tc["top_altitude_m"],
                f"interval [{r.interval_m[0]:.0f}, {r.interval_m[1]:.0f}] contains truth: {inside}")


def summarise(rows, links):
    """Print the summary of ``rows`` and ``links`` (as :func:`run_case` fills them)."""
    import collections

    from scipy.stats import spearmanr, theilslopes

    print("\nsummary (median |relative error| [95 % bootstrap interval over the clouds], max, signed median, count)")
    g = collections.defaultdict(list)
    cover = collections.defaultdict(list)
    metres = collections.defaultdict(list)  # est - truth of heights [m]
    points = collections.defaultdict(list)  # matched points or outline pixels per estimate (" n N ")
    for tag, method, q, est, truth, rel, extra in rows:
        if q != "pos_interval":
            g[(tag.split("/")[1], method, q)].append(rel)
        if q in ("base", "top"):
            metres[(tag.split("/")[1], method, q)].append(est - truth)
            m = re.search(r" n (\d+) ", f" {extra} ")
            if m:
                points[(tag.split("/")[1], method, q)].append(int(m.group(1)))
        if "contains truth" in extra:
            cover[(tag.split("/")[1], method)].append(extra.endswith("True"))
    for k, v in sorted(g.items()):
        v = np.asarray(v, float)
        sv = v[np.isfinite(v)]
        ok = np.abs(sv)
        med, lo, hi = median_interval(ok)
        print(f"{k[0]:11s} {k[1]:24s} {k[2]:9s} median {med:.3f} [{lo:.3f}, {hi:.3f}]  "
              f"max {np.max(ok) if ok.size else float('nan'):.3f}  signed {np.median(sv) if sv.size else float('nan'):+.3f}"
              f"  n {ok.size}/{v.size}")
    for k, v in sorted(cover.items()):
        print(f"{k[0]:11s} {k[1]:24s} interval contains the truth in {sum(v)}/{len(v)}")
    print("\nheights, est - truth [m]: signed median [25th, 75th percentile]; points per estimate (median)")
    for k, v in sorted(metres.items()):
        v = np.asarray(v, float)
        v = v[np.isfinite(v)]
        if v.size:
            q1, q2, q3 = np.percentile(v, [25, 50, 75])
            n = f"  points {np.median(points[k]):.0f}" if points.get(k) else ""
            print(f"{k[0]:11s} {k[1]:24s} {k[2]:5s} {q2:+7.0f} [{q1:+.0f}, {q3:+.0f}] m  n {v.size}{n}")
    print("\ntwo-camera position vs the plane-sweep base (relative errors; along = slope x base + offset, "
          "Theil-Sen, with Spearman's rank correlation)")
    for (rep, key), v in sorted(links.items()):
        b, al, ac = (np.asarray(x, float) for x in zip(*v))
        if b.size < 3:
            continue
        slope, offset, _, _ = theilslopes(al, b)
        print(f"{rep:11s} {key:20s} n {b.size}  along: median {np.median(al):+.3f}, |.| {np.median(np.abs(al)):.3f}; "
              f"across |.| {np.median(np.abs(ac)):.3f}; along = {slope:.2f} x base {offset:+.3f} "
              f"(rho {spearmanr(b, al)[0]:.2f}, residual |.| {np.median(np.abs(al - slope * b - offset)):.3f})")


def save_rows(path, rows, links):
    """Write ``rows`` and ``links`` to ``path`` as JSON (atomically), for ``--summarise``."""
    path = pathlib.Path(path)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps({"rows": [list(r) for r in rows],
                               "links": [[rep, key, [list(x) for x in v]] for (rep, key), v in links.items()]}))
    tmp.replace(path)


def load_rows(paths):
    """Rows and links merged from the ``--rows-json`` files ``paths``."""
    rows, links = [], {}
    for p in paths:
        d = json.loads(pathlib.Path(p).read_text())
        rows += [tuple(r) for r in d["rows"]]
        for rep, key, v in d["links"]:
            links.setdefault((rep, key), []).extend(tuple(x) for x in v)
    return rows, links


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default=None)
    ap.add_argument("--spp", type=int, default=16)
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--texture", type=float, default=0.0,
                    help="render.cloud_texture of the surface clouds (0: uniform skin)")
    ap.add_argument("--base-rounding", type=float, default=DEFAULT_BASE_ROUNDING,
                    help=f"the clouds' base_rounding (default {DEFAULT_BASE_ROUNDING:g}, the generator's; "
                         "1: undercut lower edge, 0: right-angled)")
    ap.add_argument("--proj", nargs="*", default=["equidistant", "equisolid", "orthographic", "stereographic"])
    ap.add_argument("--rep", nargs="*", default=["surface", "volume"], choices=["surface", *VOLUME_VARIANTS],
                    help="surface; volume (microphysical optics, the default volume); volume_bulk (the old bulk "
                         "volumes)")
    ap.add_argument("--no-noise", action="store_true", help="sensor noise off")
    ap.add_argument("--clouds", nargs="*", default=["bench"],
                    help="cloud sets: bench (the benchmark's), validation (no parameter was chosen on it), "
                         "random<seed> (random_clouds)")
    ap.add_argument("--random", type=int, default=0, metavar="N",
                    help="add the cloud sets random1 ... randomN")
    ap.add_argument("--segmentation", default=EstimateOptions().segmentation,
                    help=f"the estimators' cloud segmentation (default {EstimateOptions().segmentation!r}, the "
                         f"harness's; the estimators' own default is {DEFAULT_SEGMENTATION!r})")
    ap.add_argument("--far-edge-floor", action="store_true",
                    help="print the far-edge centre model's error with exact inputs (no render) and stop")
    ap.add_argument("--rows-json", default=None, metavar="FILE",
                    help="write every estimate row to FILE (JSON) after each case")
    ap.add_argument("--summarise", nargs="+", default=None, metavar="FILE",
                    help="print the summary of earlier --rows-json files (merged) and stop")
    a = ap.parse_args(argv)
    if a.summarise:
        summarise(*load_rows(a.summarise))
        return
    sets = list(a.clouds) + [f"random{i}" for i in range(1, a.random + 1)]
    for name in sets:
        cloud_set(name)  # fail early on a bad name
    if a.far_edge_floor:
        e = far_edge_floor(sets, a.base_rounding)
        med, lo, hi = median_interval(np.abs(e))
        print(f"far-edge model with exact inputs, base_rounding {a.base_rounding:g}: |error| / range median "
              f"{med:.4f} [{lo:.4f}, {hi:.4f}], signed median {np.median(e):+.4f}, within 2 %: "
              f"{int(np.sum(np.abs(e) < 0.02))}/{e.size}")
        return
    out = pathlib.Path(a.out or tempfile.mkdtemp(prefix="bench_geometry_"))
    rows, links = [], {}
    for name in sets:
        for rep in a.rep:
            for proj in a.proj:
                rd = case_dir(out, proj, rep, a.size, a.spp, noise=not a.no_noise, clouds=name, texture=a.texture,
                              base_rounding=a.base_rounding)
                run_case(rd, rows, f"{proj}/{rep}" if len(sets) == 1 else f"{name}:{proj}/{rep}", links,
                         segmentation=a.segmentation)
                if a.rows_json:
                    save_rows(a.rows_json, rows, links)
    summarise(rows, links)


if __name__ == "__main__":
    main()
