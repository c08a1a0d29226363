"""Diesel engine and hydraulic power model of the excavator (pure JAX), for the Table 2.1 features.

The thesis' simulator reports engine power, torque, speed and fuel use (Table 2.1) and three of them,
averaged since the start of the session, are the inputs of the dynamics reward model (Table 2.3:
average engine torque, average engine power, average fuel consumption).  Vortex' engine model is not
published; this one is a small, documented stand-in with the machine's public numbers, calibrated so that
the simulated experts of :mod:`jaxprior.reward.operators` land in the expert column of Table 2.6
(section "Calibration" below; :meth:`EngineParams.uncalibrated` keeps the engine as it was before):

1. **Hydraulic demand.**  The joint power ``τ_j ω_j`` (actuator torque, including the load-holding part,
   times joint speed) is split into a *driving* part ``P_drive = Σ_j max(τ_j ω_j, 0)`` (the pump pushes
   the load) and an *overrunning* part ``P_over = Σ_j max(-τ_j ω_j, 0)`` (the load drives the actuator:
   boom lowering under gravity, swing braking).  The pump delivers ``P_hyd = (P_drive + c_o P_over) / η``
   with a hydraulic efficiency ``η = 0.6`` (pump, valves, lines, cylinders/motor) and an overrunning share
   ``c_o = 0.1``: an overrunning load is metered out through the valve (its energy heats the oil in the
   meter-out orifice or the swing relief valves), and the pump only refills the growing chamber, at the
   stand-by / back pressure of about 3 MPa against the ~32 MPa of working pressure, i.e. ~1/10 of the
   power of driving the same motion.  (Uncalibrated: ``c_o = 1``, ``P_hyd = Σ_j |τ_j ω_j| / η``.)
2. **Auxiliary load** (fan, alternator, charge pump, pump stand-by losses): ``P_aux = 4 kW`` at low idle,
   growing in proportion to engine speed.  At rest the engine therefore delivers ``P_aux`` only: the
   *idle power* (3.4 % of rated power, 6.6 % of peak torque at 800 rpm).
3. **Governor.**  The engine speed follows a target between low idle ``n_idle = 800`` rpm and the rated
   speed (1,800 rpm, CAT 320 sheet), through a first-order lag of 0.4 s.  Power on demand: light work is
   done at low idle, where the engine has the torque for it (``T_max ω_idle`` = 61 kW) and burns least,
   and the speed rises linearly once the demand ``l_d = P_hyd / P_rated`` exceeds ``l_0 = 0.25``:
   ``n* = n_idle + (n_rated - n_idle) clip((l_d - l_0) / (1 - l_0), 0, 1) ** γ`` with ``γ = 1``.
   (Uncalibrated: ``n_idle = 1000`` rpm, ``l_0 = 0``, ``γ = 1/2``: the engine sped up at any load.)
4. **Power and torque.**  The delivered power is ``P = min(P_hyd + P_aux, P_rated, T_max ω)`` with
   ``P_rated = 119 kW`` (thesis §2.2.2) and a peak torque ``T_max = 1.15 P_rated / ω_rated`` (a
   typical 15 % torque rise, ~725 N·m); the engine torque is ``T = P / ω``.  Demand above the available
   power is not fed back into the joints (the hydraulics are not slowed down) - a simplification.
5. **Fuel.**  Brake-specific fuel consumption as a function of the load fraction ``l = P / P_rated`` and
   the speed ``n``: ``BSFC(l, n) = 185 + 12 (n / n_rated) ** 1.5 / max(l, 0.02) + 30 (l - 0.7)²`` g/kWh.
   The middle term is the no-load fuel (friction and pumping losses): friction power is speed times a
   friction mean effective pressure that itself grows with speed (Chen & Flynn, SAE 650733, 1965), hence
   the exponent 1.5 (uncalibrated: 0, the same no-load fuel at every speed).  At rated speed the map is
   about 200 g/kWh from 70 % to full load, 210 g/kWh at half load and 240 g/kWh at a quarter, the usual
   shape of a modern 7 L diesel's map along its operating line.  Fuel rate ``= P BSFC / ρ`` with diesel
   density ``ρ = 0.835 kg/L`` (EN 590: 0.820-0.845 kg/L at 15 °C): 1.5 L/h at low idle (uncalibrated:
   2.7 L/h at 1,000 rpm), 28.5 L/h at rated power (the *maximum rate* of ``fuel_rate_pct``).
6. **Idling.**  The machine is idling while the joint power ``Σ_j |τ_j ω_j|`` is below 1 kW.
   ``idle_time_s`` adds up the idle time; ``idle_count`` counts the times the machine was *left idling*,
   i.e. an idle spell reaching 1 s.

Averages are plain running means over the control steps since the episode start (all steps have the
same duration), exactly the "average over the elapsed time" of Table 2.1.  Percentages are of the
maximum: power of ``P_rated``, torque of ``T_max``, speed of ``n_rated``, fuel rate of the rated-power
fuel rate.

How our features map onto Table 2.6's columns
----------------------------------------------
* "Avg. Torque (in %)" is ``engine_torque_avg_pct`` (running mean of ``T / T_max``).
* "Avg. Power (in %)" is ``engine_avg_power_pct`` (running mean of ``P / P_rated``, 119 kW).
* "Avg. Fuel Consumption (in %)" is ``fuel_rate_avg_lph``, in **L/h**, not ``fuel_rate_avg_pct``.  The
  thesis' only fuel average (Table 2.1) is "Fuel-consumption rate average (L h⁻¹)", and its expert values
  3-5 fit L/h: at the experts' 10-20 % of 119 kW (12-24 kW) they are 175-210 g/kWh, near a diesel's
  best, while 3-5 % of the rated-power fuel rate (0.85-1.4 L/h) would be 50-60 g/kWh (3 % at 10 % power,
  5 % at 20 %), a quarter of any diesel's best BSFC and less than the engine burns idling.

Calibration (the defaults; ``EngineParams.uncalibrated()`` is the earlier engine)
---------------------------------------------------------------------------------
With the earlier engine the simulated experts averaged 31-85 % power and 36-81 % torque
(docs/results/ch2_medium_separation.md), against the thesis' 10-20 % and 24-34 %.  Each change above has a
physical reason, and two of them were chosen where the physics leaves room, looking at Table 2.6:

* ``n_idle = 800`` rpm, the low end of 20-t excavators' 800-1,000 rpm.  In our model
  ``torque % / power % = n_rated / (1.15 n)``; every row of Table 2.6 has a ratio near 2 (experts 24-34
  vs 10-20; Task 51.73 / 26.77 = 1.93, Dynamic 2.02, Safety 1.91, Dynamic+Safety 1.96), which this model
  gives at ``n ≈ 800`` rpm: the thesis' machine did the course near low idle.  ``l_0 = 0.25`` keeps it
  there for the experts' light loads.
* ``c_o = 0.1`` and the friction exponent 1.5 follow from the reasons given in 1. and 5.; the value of
  ``c_o`` (0.1, not the 0.15 first tried) and the exponent (1.5, not 1) were settled while comparing the
  simulated experts' fuel with the thesis' 3-5 L/h: both are inside their physical range, but the choice
  was not blind to the result.
* No BSFC constant was changed: our map cannot give the thesis' fuel slope (Table 2.6's four policies
  differ by 0.15 L/h per kW, i.e. 130 g/kWh at the margin, below any diesel's), so our experts meet
  3-5 L/h only in the lower half of the 10-20 % power range.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
from flax import struct


@dataclasses.dataclass(frozen=True)
class EngineParams:
    """Static engine parameters (see the module docstring for their sources)."""

    rated_power_kw: float = 119.0
    rated_rpm: float = 1800.0
    idle_rpm: float = 800.0
    torque_rise: float = 1.15
    hydraulic_efficiency: float = 0.6
    aux_power_kw: float = 4.0
    rpm_tau_s: float = 0.4
    idle_threshold_kw: float = 1.0
    idle_min_s: float = 1.0
    bsfc_base: float = 185.0
    bsfc_low_load: float = 12.0
    bsfc_curve: float = 30.0
    bsfc_best_load: float = 0.7
    diesel_density_kg_per_l: float = 0.835
    overrun_share: float = 0.1
    governor_idle_load: float = 0.25
    governor_exponent: float = 1.0
    friction_speed_exponent: float = 1.5

    @classmethod
    def uncalibrated(cls) -> "EngineParams":
        """The engine before the Table 2.6 calibration (1,000 rpm idle, square-root governor from idle, overrunning
        joint power charged in full, speed-independent no-load fuel): experts at 31-85 % power."""
        return cls(idle_rpm=1000.0, overrun_share=1.0, governor_idle_load=0.0, governor_exponent=0.5,
                   friction_speed_exponent=0.0)

    def __post_init__(self):
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"EngineParams.{f.name}: expected a finite number >= 0, got {v!r}")
        if self.idle_rpm <= 0 or self.rated_rpm <= self.idle_rpm:
            raise ValueError(
                f"EngineParams: need 0 < idle_rpm < rated_rpm, got idle_rpm={self.idle_rpm}, rated_rpm={self.rated_rpm}"
            )
        if not 0 < self.hydraulic_efficiency <= 1:
            raise ValueError(f"EngineParams.hydraulic_efficiency: expected in (0, 1], got {self.hydraulic_efficiency}")
        if self.overrun_share > 1:
            raise ValueError(f"EngineParams.overrun_share: expected in [0, 1], got {self.overrun_share}")
        if self.governor_idle_load >= 1:
            raise ValueError(f"EngineParams.governor_idle_load: expected in [0, 1), got {self.governor_idle_load}")
        if self.governor_exponent <= 0:
            raise ValueError(f"EngineParams.governor_exponent: expected > 0, got {self.governor_exponent}")

    @property
    def rated_omega(self) -> float:
        return self.rated_rpm * 2 * math.pi / 60

    @property
    def max_torque_nm(self) -> float:
        return self.torque_rise * self.rated_power_kw * 1e3 / self.rated_omega

    def bsfc(self, load, rpm=None):
        """Brake-specific fuel consumption (g/kWh) at load fraction ``load`` and engine speed ``rpm`` (default: rated).

        The no-load (friction and pumping) term scales with ``(rpm / rated_rpm) ** friction_speed_exponent``.
        """
        load = jnp.asarray(load, jnp.float32)
        speed = 1.0 if rpm is None else (jnp.asarray(rpm, jnp.float32) / self.rated_rpm) ** self.friction_speed_exponent
        return (self.bsfc_base + self.bsfc_low_load * speed / jnp.maximum(load, 0.02)
                + self.bsfc_curve * (load - self.bsfc_best_load) ** 2)

    def governor_target(self, p_hyd_kw):
        """Engine speed (rpm) the governor heads for at hydraulic demand ``p_hyd_kw``."""
        demand = jnp.clip(jnp.asarray(p_hyd_kw, jnp.float32) / self.rated_power_kw, 0.0, 1.0)
        rise = jnp.clip((demand - self.governor_idle_load) / (1.0 - self.governor_idle_load), 0.0, 1.0)
        return self.idle_rpm + (self.rated_rpm - self.idle_rpm) * rise**self.governor_exponent

    @property
    def max_fuel_rate_lph(self) -> float:
        # plain Python arithmetic (bsfc at load 1): this is also read inside jit, where jnp would trace
        bsfc_full = self.bsfc_base + self.bsfc_low_load / 1.0 + self.bsfc_curve * (1.0 - self.bsfc_best_load) ** 2
        return float(self.rated_power_kw * bsfc_full / 1e3 / self.diesel_density_kg_per_l)


@struct.dataclass
class EngineState:
    """Engine speed and the sums behind the running averages since the episode start."""

    rpm: jax.Array
    steps: jax.Array  # control steps since the episode start
    sum_power_pct: jax.Array
    sum_torque_pct: jax.Array
    sum_fuel_lph: jax.Array
    sum_rpm_pct: jax.Array
    fuel_used_l: jax.Array
    idle_count: jax.Array
    idle_time_s: jax.Array
    idle_run_s: jax.Array  # length of the current idle spell


#: Keys of :func:`engine_outputs` / :func:`engine_step`'s outputs, in a fixed order.
ENGINE_KEYS = (
    "hydraulic_power_kw",
    "engine_power_kw",
    "engine_power_pct",
    "engine_avg_power_pct",
    "engine_torque_nm",
    "engine_torque_pct",
    "engine_torque_avg_pct",
    "engine_rpm",
    "engine_rpm_pct",
    "engine_rpm_avg_pct",
    "fuel_rate_lph",
    "fuel_rate_pct",
    "fuel_rate_avg_lph",
    "fuel_rate_avg_pct",
    "fuel_used_l",
    "idle",
    "idle_count",
    "idle_time_s",
)


def engine_init(p: EngineParams) -> EngineState:
    z = jnp.zeros((), jnp.float32)
    return EngineState(
        rpm=jnp.asarray(p.idle_rpm, jnp.float32),
        steps=jnp.zeros((), jnp.int32),
        sum_power_pct=z,
        sum_torque_pct=z,
        sum_fuel_lph=z,
        sum_rpm_pct=z,
        fuel_used_l=z,
        idle_count=z,
        idle_time_s=z,
        idle_run_s=z,
    )


def _hydraulic_kw(p: EngineParams, mech_power_w, overrun_power_w):
    """Pump power (kW) for driving joint power ``mech_power_w`` and overrunning joint power ``overrun_power_w`` (W)."""
    return (mech_power_w + p.overrun_share * overrun_power_w) / 1e3 / p.hydraulic_efficiency


def _instant(p: EngineParams, rpm, p_hyd):
    """Instantaneous power (kW), torque (N m) and fuel rate (L/h) at engine speed ``rpm`` and pump power ``p_hyd``."""
    omega = rpm * (2 * math.pi / 60)
    p_aux = p.aux_power_kw * rpm / p.idle_rpm
    p_avail = jnp.minimum(p.rated_power_kw, p.max_torque_nm * omega / 1e3)
    power = jnp.minimum(p_hyd + p_aux, p_avail)
    torque = power * 1e3 / omega
    fuel = power * p.bsfc(power / p.rated_power_kw, rpm) / 1e3 / p.diesel_density_kg_per_l
    return power, torque, fuel


def _outputs(p: EngineParams, s: EngineState, mech_power_w, power, torque, fuel, idle) -> dict:
    n = jnp.maximum(s.steps, 1).astype(jnp.float32)
    has = s.steps > 0
    power_pct = 100.0 * power / p.rated_power_kw
    torque_pct = 100.0 * torque / p.max_torque_nm
    rpm_pct = 100.0 * s.rpm / p.rated_rpm
    fuel_pct = 100.0 * fuel / p.max_fuel_rate_lph
    avg = lambda total, now: jnp.where(has, total / n, now)  # noqa: E731  (no step yet: the value at rest)
    out = {
        "hydraulic_power_kw": mech_power_w / 1e3,
        "engine_power_kw": power,
        "engine_power_pct": power_pct,
        "engine_avg_power_pct": avg(s.sum_power_pct, power_pct),
        "engine_torque_nm": torque,
        "engine_torque_pct": torque_pct,
        "engine_torque_avg_pct": avg(s.sum_torque_pct, torque_pct),
        "engine_rpm": s.rpm,
        "engine_rpm_pct": rpm_pct,
        "engine_rpm_avg_pct": avg(s.sum_rpm_pct, rpm_pct),
        "fuel_rate_lph": fuel,
        "fuel_rate_pct": fuel_pct,
        "fuel_rate_avg_lph": avg(s.sum_fuel_lph, fuel),
        "fuel_rate_avg_pct": 100.0 * avg(s.sum_fuel_lph, fuel) / p.max_fuel_rate_lph,
        "fuel_used_l": s.fuel_used_l,
        "idle": idle.astype(jnp.float32),
        "idle_count": s.idle_count,
        "idle_time_s": s.idle_time_s,
    }
    return {k: jnp.asarray(out[k], jnp.float32) for k in ENGINE_KEYS}


def engine_outputs(p: EngineParams, s: EngineState) -> dict:
    """The Table 2.1 engine features of a machine at rest in state ``s`` (used at reset)."""
    zero = jnp.zeros((), jnp.float32)
    power, torque, fuel = _instant(p, s.rpm, zero)
    return _outputs(p, s, zero, power, torque, fuel, jnp.ones((), bool))


def engine_step(p: EngineParams, s: EngineState, mech_power_w, dt: float, overrun_power_w=0.0) -> tuple[EngineState, dict]:
    """Advance the engine by one control step of ``dt`` seconds at joint power ``mech_power_w`` (W).

    ``mech_power_w`` is the driving joint power ``Σ_j max(τ_j ω_j, 0)`` and ``overrun_power_w`` the overrunning
    one ``Σ_j max(-τ_j ω_j, 0)``, both averaged over the step (a caller with only ``Σ_j |τ_j ω_j|`` passes it as
    ``mech_power_w``).  Returns the new state and the Table 2.1 features (:data:`ENGINE_KEYS`) after the step;
    the running averages include this step.
    """
    mech_power_w = jnp.maximum(jnp.asarray(mech_power_w, jnp.float32), 0.0)
    overrun_power_w = jnp.maximum(jnp.asarray(overrun_power_w, jnp.float32), 0.0)
    p_hyd = _hydraulic_kw(p, mech_power_w, overrun_power_w)
    target = p.governor_target(p_hyd)
    alpha = 1.0 - math.exp(-dt / p.rpm_tau_s)
    rpm = s.rpm + alpha * (target - s.rpm)
    power, torque, fuel = _instant(p, rpm, p_hyd)
    joint_power_w = mech_power_w + overrun_power_w
    idle = joint_power_w < p.idle_threshold_kw * 1e3
    idle_run = jnp.where(idle, s.idle_run_s + dt, 0.0)
    left_idling = idle & (s.idle_run_s < p.idle_min_s) & (idle_run >= p.idle_min_s)
    s = EngineState(
        rpm=rpm,
        steps=s.steps + 1,
        sum_power_pct=s.sum_power_pct + 100.0 * power / p.rated_power_kw,
        sum_torque_pct=s.sum_torque_pct + 100.0 * torque / p.max_torque_nm,
        sum_fuel_lph=s.sum_fuel_lph + fuel,
        sum_rpm_pct=s.sum_rpm_pct + 100.0 * rpm / p.rated_rpm,
        fuel_used_l=s.fuel_used_l + fuel * dt / 3600.0,
        idle_count=s.idle_count + left_idling.astype(jnp.float32),
        idle_time_s=s.idle_time_s + jnp.where(idle, dt, 0.0),
        idle_run_s=idle_run,
    )
    return s, _outputs(p, s, joint_power_w, power, torque, fuel, idle)
