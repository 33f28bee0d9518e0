"""Batched vehicle dynamics in Warp.

A 6-DoF chassis carrying the whole mass; four wheels on spring-damper suspensions along the chassis'
z axis (with unsprung mass, travel stops and preload); wheel-terrain contact by rays from the wheel
centre to the rim in the wheel plane (so a rock face ahead pushes back and can be climbed) and to
both sidewalls along the axle (so a rock wall beside a wheel stops it);
chassis-terrain contact by 33 rays to the underside, bumpers, roof and sides (so the car can
high-centre, and rests on its body when it rolls over; on the CPU a group of them is skipped at once while
its box clears the terrain's height bound, with the same results);
compliant, critically damped normal contact (restitution ~0; the damping ramps in over the first
quarter of the static deflection, so the force is continuous at first touch); tyres with a tangential deflection
state and relaxation length (slip stiffness when rolling, static friction at rest) capped by the
friction circle mu*N; locked differentials; PI speed control with brakes; a rate-limited steering
servo with Ackermann geometry.

Public API: :class:`VehicleParams` and :func:`vehicle_preset`, :class:`Model`, :class:`State`,
:class:`Control`, :class:`Simulator`.
"""

from .params import GRAVITY, HMMWV, PRESETS, V4W, VehicleParams, vehicle_preset
from .simulator import Control, Model, Simulator, State

__all__ = ["GRAVITY", "HMMWV", "PRESETS", "V4W", "Control", "Model", "Simulator", "State", "VehicleParams", "vehicle_preset"]
