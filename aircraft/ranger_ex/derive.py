"""Derive every coefficient of the Ranger-EX JSBSim model from its geometry, and write ranger_ex.xml.

Run:  python aircraft/ranger_ex/derive.py            (rewrites ranger_ex.xml beside this file;
                                                       in a copy renamed NAME/ holding NAME.xml,
                                                       that file)
      python aircraft/ranger_ex/derive.py --print    (prints the derivation table only)

DERIVATION.md explains each input and formula; this script is the arithmetic, so the model
file can never drift from its derivation (a test regenerates it and compares).
Only the standard library is used so that it runs anywhere.
"""

from __future__ import annotations

import argparse
import math
import pathlib

G_MPS2 = 9.80665
RHO_SL_KGPM3 = 1.225

# ---------------------------------------------------------------- inputs (DERIVATION.md §1-§2)
INPUTS = {
    # published (Volantex 757-3 listing): span; the rest estimated, see DERIVATION.md §1
    "span_m": 1.98,
    "wing_area_m2": 0.39,          # interpolated between Ranger 1600 and Ranger 2400 (§1)
    "length_m": 1.20,
    "mass_kg": 2.8,                # FPV load-out, middle of the 2.5-3.5 kg
    "taper_ratio": 1.0,            # constant-chord foam wing
    "dihedral_deg": 3.0,
    "section_lift_slope_per_rad": 0.9 * 2.0 * math.pi,   # kappa = 0.9 (low Re, thick section)
    "section_zero_lift_aoa_deg": -3.0,                    # flat-bottomed, Clark-Y-like
    "section_cl_max": 1.25,
    "tail_arm_m": 0.75,            # wing a.c. -> tail a.c. (twin booms)
    "htail_volume": 0.50,          # Raymer Table 6.4 (homebuilt/GA 0.5)
    "htail_aspect_ratio": 4.0,
    "vtail_volume": 0.035,         # Raymer Table 6.4 (homebuilt 0.04, GA 0.04; twin fins ~0.035)
    "vtail_aspect_ratio_effective": 2.3,   # geometric 1.5 x end-plate factor 1.55 (fins on h-tail)
    "vtail_height_above_cg_m": 0.12,
    "tail_efficiency": 0.9,        # eta_h = eta_v
    "cg_fraction_mac": 0.38,       # static margin 0.10 (below)
    "elevator_effectiveness_tau": 0.55,   # 35 % chord elevator, Nelson Fig. 2.21
    "aileron_effectiveness_tau": 0.45,    # 25 % chord aileron, Nelson Fig. 2.21
    "rudder_effectiveness_tau": 0.60,     # 40 % chord rudders, Nelson Fig. 2.21
    "aileron_inner_fraction_semispan": 0.60,
    "aileron_outer_fraction_semispan": 0.95,
    "flap_fraction_span": 0.40,    # inboard flaps, both sides together
    "flap_chord_fraction": 0.25,
    "flap_max_deg": 30.0,
    "cd0": 0.030,                  # component build-up, DERIVATION.md §4
    "flap_effectiveness_tau": 0.50,       # 25 % chord plain flap, Nelson Fig. 2.21
    "flap_large_deflection_factor": 0.7,  # DATCOM 6.1.4: plain-flap lift falls off past ~20 deg
    "flap_cm_per_cl": -0.18,              # DATCOM 6.1.5: dCm ~ -0.18 dCL for a plain flap
    "stall_rounding_deg": 1.5,     # CLmax is reached this far beyond the linear-lift alpha
    "pod_cy_beta": -0.02,          # fuselage pod side force, DATCOM 5.2.1 order of magnitude
    "pod_cn_beta": -0.01,          # pod ahead of the CG is directionally destabilising
    "high_wing_cl_beta": -0.005,   # shoulder wing adds dihedral effect, DATCOM 5.1.2.1
    "sideslip_drag_per_rad2": 0.25,  # CD = |CY_beta| beta^2, beta's side force tilted back
    "adverse_yaw_factor": 0.20,    # Cn_da = -k CL Cl_da (Roskam Part VI)
    "elevator_max_deg": 25.0,
    "aileron_max_deg": 20.0,
    "rudder_max_deg": 25.0,
    "cruise_speed_design_mps": 15.0,   # speed at which the rigging puts elevator trim at zero
    # inertia: Roskam Part V radii of gyration, reduced for a UAV whose mass sits in the pod
    "radius_gyration_x": 0.20,
    "radius_gyration_y": 0.30,
    # I_zz as a share of I_xx + I_yy, not a third radius of gyration: I_xx + I_yy - I_zz =
    # 2 integral(z^2 dm) >= 0 for any body, and Roskam's R_z taken with the reduced R_x, R_y
    # broke that (0.35 gave I_zz 0.217 > 0.201). Beard & McLain's Aerosonde: 1.759/1.959
    "izz_share_of_ixx_plus_iyy": 0.90,
}


def helmbold_lift_slope(aspect_ratio: float, kappa: float) -> float:
    """DATCOM / Helmbold lift-curve slope of an unswept wing, per rad (Raymer eq. 12.6, beta=1)."""
    return 2.0 * math.pi * aspect_ratio / (2.0 + math.sqrt((aspect_ratio / kappa) ** 2 + 4.0))


def derive(p: dict[str, float]) -> dict[str, float]:
    d: dict[str, float] = {}
    b, s = p["span_m"], p["wing_area_m2"]
    c = s / b
    ar = b * b / s
    lt = p["tail_arm_m"]
    kappa = p["section_lift_slope_per_rad"] / (2.0 * math.pi)
    eta = p["tail_efficiency"]
    d.update(chord_m=c, aspect_ratio=ar)

    # tail sizes from volume coefficients
    sh = p["htail_volume"] * s * c / lt
    sv = p["vtail_volume"] * s * b / lt
    d.update(htail_area_m2=sh, vtail_area_m2=sv)

    # lift (DERIVATION.md §3)
    cla_w = helmbold_lift_slope(ar, kappa)
    cla_h = helmbold_lift_slope(p["htail_aspect_ratio"], kappa)
    deps_da = 2.0 * cla_w / (math.pi * ar)
    cla = cla_w + eta * (sh / s) * cla_h * (1.0 - deps_da)
    cl0 = cla_w * math.radians(-p["section_zero_lift_aoa_deg"])
    cl_max = 0.9 * p["section_cl_max"]       # Raymer eq. 12.15 (unswept, high aspect ratio)
    alpha_stall_rad = (cl_max - cl0) / cla + math.radians(p["stall_rounding_deg"])
    vh = p["htail_volume"]
    cl_q = 2.0 * eta * vh * cla_h
    cl_alphadot = 2.0 * eta * vh * cla_h * deps_da
    tau_e = p["elevator_effectiveness_tau"]
    cl_de = eta * (sh / s) * cla_h * tau_e
    d.update(cla_wing_per_rad=cla_w, cla_htail_per_rad=cla_h, downwash_gradient=deps_da,
             cl_alpha_per_rad=cla, cl0=cl0, cl_max=cl_max, alpha_stall_deg=math.degrees(alpha_stall_rad),
             cl_q=cl_q, cl_alphadot=cl_alphadot, cl_de_per_rad=cl_de)

    # flaps: plain flap, Raymer eq. 12.21 / DATCOM sect. 6.1.4
    tau_f = p["flap_effectiveness_tau"]
    dcl_dflap = cla_w * tau_f * p["flap_fraction_span"]       # per rad, linear range
    d.update(cl_flap_per_rad=dcl_dflap,
             cl_flap_at_max=p["flap_large_deflection_factor"] * dcl_dflap * math.radians(p["flap_max_deg"]),
             )

    # drag (§4): Oswald efficiency Raymer eq. 12.48
    e = 1.78 * (1.0 - 0.045 * ar ** 0.68) - 0.64
    k = 1.0 / (math.pi * e * ar)
    # Raymer eq. 12.61, plain flap: dCD = 0.0074 (cf/c)(Sflapped/S)(delta_deg - 10)
    cd_flap_at_max = 0.0074 * p["flap_chord_fraction"] * p["flap_fraction_span"] * (p["flap_max_deg"] - 10.0)
    d.update(oswald_e=e, induced_k=k, cd0=p["cd0"], cd_flap_at_max=cd_flap_at_max)

    # pitch (§5); moments are about the CG, so AERORP = CG in the XML
    h_n = 0.25 + eta * vh * (cla_h / cla) * (1.0 - deps_da)
    sm = h_n - p["cg_fraction_mac"]
    cm_alpha = -cla * sm
    cm_q = -2.0 * eta * vh * cla_h * (lt / c)
    cm_alphadot = cm_q * deps_da
    cm_de = -eta * vh * cla_h * tau_e
    q_design = 0.5 * RHO_SL_KGPM3 * p["cruise_speed_design_mps"] ** 2
    cl_design = p["mass_kg"] * G_MPS2 / (q_design * s)
    alpha_design = (cl_design - cl0) / cla
    cm0 = -cm_alpha * alpha_design     # rigging (tail incidence) trims 15 m/s at zero elevator
    cm_flap_per_rad = p["flap_cm_per_cl"] * dcl_dflap
    d.update(neutral_point_mac=h_n, static_margin=sm, cm_alpha_per_rad=cm_alpha, cm_q=cm_q,
             cm_alphadot=cm_alphadot, cm_de_per_rad=cm_de, cl_design=cl_design,
             alpha_design_deg=math.degrees(alpha_design), cm0=cm0, cm_flap_per_rad=cm_flap_per_rad)

    # lateral-directional (§6)
    cla_v = helmbold_lift_slope(p["vtail_aspect_ratio_effective"], kappa)
    vv = p["vtail_volume"]
    zv = p["vtail_height_above_cg_m"]
    cy_beta_v = -eta * (sv / s) * cla_v
    cy_beta = cy_beta_v + p["pod_cy_beta"]
    cn_beta = eta * vv * cla_v + p["pod_cn_beta"]
    lam = p["taper_ratio"]
    cl_beta_dihedral = -cla_w * math.radians(p["dihedral_deg"]) * (1.0 + 2.0 * lam) / (6.0 * (1.0 + lam))
    cl_beta_fin = cy_beta_v * zv / b
    cl_beta_high_wing = p["high_wing_cl_beta"]
    cl_beta = cl_beta_dihedral + cl_beta_fin + cl_beta_high_wing
    cl_p = -(cla_w / 12.0) * (1.0 + 3.0 * lam) / (1.0 + lam)      # strip theory, Nelson eq. 3.46
    cl_r_fin = -2.0 * (lt / b) * (zv / b) * cy_beta_v
    cn_r = -2.0 * eta * vv * (lt / b) * cla_v - p["cd0"] / 4.0
    cy_r = -2.0 * (lt / b) * cy_beta_v
    y1 = p["aileron_inner_fraction_semispan"] * b / 2.0
    y2 = p["aileron_outer_fraction_semispan"] * b / 2.0
    cl_da = 2.0 * cla_w * p["aileron_effectiveness_tau"] * c * (y2 ** 2 - y1 ** 2) / 2.0 / (s * b)
    cn_da = -p["adverse_yaw_factor"] * cl_design * cl_da
    tau_r = p["rudder_effectiveness_tau"]
    cy_dr = eta * (sv / s) * cla_v * tau_r
    cn_dr = -eta * vv * cla_v * tau_r
    cl_dr = cy_dr * zv / b
    d.update(cla_vtail_per_rad=cla_v, cy_beta=cy_beta, cn_beta=cn_beta, cl_beta=cl_beta,
             cl_beta_dihedral=cl_beta_dihedral, cl_beta_fin=cl_beta_fin, cl_p=cl_p,
             cl_r_fin=cl_r_fin, cn_r=cn_r, cy_r=cy_r, cl_da_per_rad=cl_da, cn_da_per_rad=cn_da,
             cy_dr_per_rad=cy_dr, cn_dr_per_rad=cn_dr, cl_dr_per_rad=cl_dr)

    # inertia (§2): I = m (R * l / 2)^2 with l = b, L (Roskam Part V eq. 4.1-4.2); I_zz from
    # the perpendicular-axis relation, with the mass's vertical spread it implies reported
    m = p["mass_kg"]
    ixx = m * (p["radius_gyration_x"] * b / 2.0) ** 2
    iyy = m * (p["radius_gyration_y"] * p["length_m"] / 2.0) ** 2
    izz = p["izz_share_of_ixx_plus_iyy"] * (ixx + iyy)
    d.update(ixx_kgm2=ixx, iyy_kgm2=iyy, izz_kgm2=izz,
             vertical_mass_spread_rms_m=math.sqrt((ixx + iyy - izz) / (2.0 * m)))
    d["wing_loading_npm2"] = m * G_MPS2 / s
    d["stall_speed_sl_estimate_mps"] = math.sqrt(2.0 * d["wing_loading_npm2"] / (RHO_SL_KGPM3 * cl_max))
    return d


def lift_table(d: dict[str, float]) -> list[tuple[float, float]]:
    """CL(alpha) of the clean aircraft, alpha in deg: linear, rounded peak, post-stall plateau."""
    cl0, cla, clmax = d["cl0"], d["cl_alpha_per_rad"], d["cl_max"]
    a_stall = d["alpha_stall_deg"]
    lin = lambda a_deg: cl0 + cla * math.radians(a_deg)  # noqa: E731
    a_neg_stall = -10.0
    rows = [(-90.0, 0.0), (-45.0, -0.75), (-30.0, -0.70), (-15.0, 0.85 * lin(a_neg_stall)),
            (a_neg_stall, lin(a_neg_stall)), (-5.0, lin(-5.0)), (0.0, lin(0.0)), (5.0, lin(5.0)),
            (a_stall - 4.0, lin(a_stall - 4.0)), (a_stall - 2.0, 0.5 * (lin(a_stall - 2.0) + clmax)),
            (a_stall, clmax), (a_stall + 1.5, 0.93 * clmax), (a_stall + 3.0, 0.80 * clmax),
            (a_stall + 6.0, 0.72 * clmax), (30.0, 0.80), (45.0, 0.85), (60.0, 0.60), (90.0, 0.0)]
    return rows


def drag_table(d: dict[str, float], lift: list[tuple[float, float]]) -> list[tuple[float, float]]:
    """CD(alpha): CD0 + K CL^2 on the attached branch; separated flow towards a flat plate (1.2)."""
    a_stall = d["alpha_stall_deg"]
    rows = []
    for a_deg, cl in lift:
        cd = d["cd0"] + d["induced_k"] * cl * cl
        excess = max(0.0, abs(a_deg) - (a_stall if a_deg > 0 else 10.0))
        if excess > 0.0:
            # separated-flow drag rising as sin^2 towards the flat-plate 1.2 at 90 deg
            cd += 1.2 * math.sin(math.radians(min(90.0, abs(a_deg)))) ** 2 * min(1.0, excess / 15.0)
        rows.append((a_deg, cd))
    return rows


def pitch_stall_table(d: dict[str, float]) -> list[tuple[float, float]]:
    """Extra nose-down Cm after the stall (tail still flying, wing a.c. moves aft)."""
    a = d["alpha_stall_deg"]
    return [(-90.0, 0.3), (-15.0, 0.05), (-10.0, 0.0), (a, 0.0), (a + 3.0, -0.05), (a + 8.0, -0.12),
            (90.0, -0.5)]


def table_xml(rows: list[tuple[float, float]], indent: str) -> str:
    return "\n".join(f"{indent}{math.radians(a):9.4f} {v:9.4f}" for a, v in rows)


def render_xml(p: dict[str, float], d: dict[str, float]) -> str:
    lift = lift_table(d)
    drag = drag_table(d, lift)
    cm_stall = pitch_stall_table(d)
    t = "                "
    cg_x = p["cg_fraction_mac"] * d["chord_m"]   # structural x from the wing leading edge
    # Clr and Cnp scale with CL (strip theory); the functions carry CL = cl0 + cla * alpha
    values = {**p, **d, "cg_x_m": cg_x, "lift_table": table_xml(lift, t),
              "drag_table": table_xml(drag, t), "cm_stall_table": table_xml(cm_stall, t),
              "elevator_max_rad": math.radians(p["elevator_max_deg"]),
              "aileron_max_rad": math.radians(p["aileron_max_deg"]),
              "rudder_max_rad": math.radians(p["rudder_max_deg"]),
              "flap_cl_per_deg": d["cl_flap_at_max"] / p["flap_max_deg"],
              "flap_cm_per_deg": d["cm_flap_per_rad"] * p["flap_large_deflection_factor"] * math.radians(1.0),
              "prop_x_m": cg_x + 0.35, "tail_x_m": cg_x + p["tail_arm_m"],
              "half_span_m": p["span_m"] / 2.0}
    template = (pathlib.Path(__file__).with_name("ranger_ex.xml.in")).read_text()
    return template.format(**{k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in values.items()})


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--print", action="store_true", help="print the derivation only")
    args = ap.parse_args()
    d = derive(INPUTS)
    for key, val in {**INPUTS, **d}.items():
        print(f"{key:34s} {val:12.5g}")
    if not args.print:
        here = pathlib.Path(__file__).resolve().parent
        own = here / f"{here.name}.xml"
        text = render_xml(INPUTS, d)
        if here.name != "ranger_ex" and own.is_file():
            # a copy of this folder made into a new airframe (README "Adding an airframe":
            # NAME/NAME.xml) is read as NAME.xml: writing ranger_ex.xml beside it left the
            # model the simulator flies unchanged, without a word
            out = own
            text = text.replace('<fdm_config name="ranger_ex"',
                                f'<fdm_config name="{here.name}"', 1)
        else:
            out = here / "ranger_ex.xml"
        out.write_text(text)
        print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
