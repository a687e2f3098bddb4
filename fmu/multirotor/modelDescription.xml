<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="memcosim.multirotor" guid="{4e9cf6b8-3fb5-473e-8094-5f94372ea0ac}" description="Point-mass multirotor with a cascaded position/velocity controller, dynamic limits and a propulsion power model (memcosim)" author="memcosim" version="1.0" generationTool="memcosim fmu.build" variableNamingConvention="flat" numberOfEventIndicators="0">
  <CoSimulation modelIdentifier="multirotor" canHandleVariableCommunicationStepSize="true" canGetAndSetFMUstate="true" canSerializeFMUstate="true" canNotUseMemoryManagementFunctions="true" providesDirectionalDerivative="false">
    <SourceFiles>
      <File name="fmi2_glue.c"/>
      <File name="multirotor.c"/>
    </SourceFiles>
  </CoSimulation>
  <UnitDefinitions>
    <Unit name="m"><BaseUnit m="1"/></Unit>
    <Unit name="m/s"><BaseUnit m="1" s="-1"/></Unit>
    <Unit name="m/s2"><BaseUnit m="1" s="-2"/></Unit>
    <Unit name="rad"><BaseUnit rad="1"/></Unit>
    <Unit name="rad/s"><BaseUnit rad="1" s="-1"/></Unit>
    <Unit name="W"><BaseUnit kg="1" m="2" s="-3"/></Unit>
    <Unit name="J"><BaseUnit kg="1" m="2" s="-2"/></Unit>
    <Unit name="kg"><BaseUnit kg="1"/></Unit>
    <Unit name="kg/m3"><BaseUnit kg="1" m="-3"/></Unit>
    <Unit name="1/s"><BaseUnit s="-1"/></Unit>
    <Unit name="s"><BaseUnit s="1"/></Unit>
    <Unit name="1"><BaseUnit/></Unit>
  </UnitDefinitions>
  <LogCategories>
    <Category name="logStatusError" description="Errors: refused calls and their reasons"/>
  </LogCategories>
  <DefaultExperiment startTime="0" stopTime="15" stepSize="0.1"/>
  <ModelVariables>
    <!-- 1 -->
    <ScalarVariable name="x_sp" valueReference="0" description="Setpoint north (NED)" causality="input" variability="continuous">
      <Real unit="m" start="0"/>
    </ScalarVariable>
    <!-- 2 -->
    <ScalarVariable name="y_sp" valueReference="1" description="Setpoint east (NED)" causality="input" variability="continuous">
      <Real unit="m" start="0"/>
    </ScalarVariable>
    <!-- 3 -->
    <ScalarVariable name="z_sp" valueReference="2" description="Setpoint down (NED; negative is above home)" causality="input" variability="continuous">
      <Real unit="m" start="-10"/>
    </ScalarVariable>
    <!-- 4 -->
    <ScalarVariable name="yaw_sp" valueReference="3" description="Yaw setpoint (0 = north, positive clockwise seen from above)" causality="input" variability="continuous">
      <Real unit="rad" start="0"/>
    </ScalarVariable>
    <!-- 5 -->
    <ScalarVariable name="x" valueReference="4" description="Position north (NED)" causality="output" variability="continuous" initial="calculated">
      <Real unit="m"/>
    </ScalarVariable>
    <!-- 6 -->
    <ScalarVariable name="y" valueReference="5" description="Position east (NED)" causality="output" variability="continuous" initial="calculated">
      <Real unit="m"/>
    </ScalarVariable>
    <!-- 7 -->
    <ScalarVariable name="z" valueReference="6" description="Position down (NED)" causality="output" variability="continuous" initial="calculated">
      <Real unit="m"/>
    </ScalarVariable>
    <!-- 8 -->
    <ScalarVariable name="vx" valueReference="7" description="Velocity north" causality="output" variability="continuous" initial="calculated">
      <Real unit="m/s"/>
    </ScalarVariable>
    <!-- 9 -->
    <ScalarVariable name="vy" valueReference="8" description="Velocity east" causality="output" variability="continuous" initial="calculated">
      <Real unit="m/s"/>
    </ScalarVariable>
    <!-- 10 -->
    <ScalarVariable name="vz" valueReference="9" description="Velocity down" causality="output" variability="continuous" initial="calculated">
      <Real unit="m/s"/>
    </ScalarVariable>
    <!-- 11 -->
    <ScalarVariable name="ax" valueReference="10" description="Acceleration north (last internal sub-step)" causality="output" variability="continuous" initial="calculated">
      <Real unit="m/s2"/>
    </ScalarVariable>
    <!-- 12 -->
    <ScalarVariable name="ay" valueReference="11" description="Acceleration east (last internal sub-step)" causality="output" variability="continuous" initial="calculated">
      <Real unit="m/s2"/>
    </ScalarVariable>
    <!-- 13 -->
    <ScalarVariable name="az" valueReference="12" description="Acceleration down (last internal sub-step)" causality="output" variability="continuous" initial="calculated">
      <Real unit="m/s2"/>
    </ScalarVariable>
    <!-- 14 -->
    <ScalarVariable name="roll" valueReference="13" description="Roll angle from the commanded acceleration" causality="output" variability="continuous" initial="calculated">
      <Real unit="rad"/>
    </ScalarVariable>
    <!-- 15 -->
    <ScalarVariable name="pitch" valueReference="14" description="Pitch angle from the commanded acceleration" causality="output" variability="continuous" initial="calculated">
      <Real unit="rad"/>
    </ScalarVariable>
    <!-- 16 -->
    <ScalarVariable name="yaw" valueReference="15" description="Yaw angle, wrapped to [-pi, pi)" causality="output" variability="continuous" initial="calculated">
      <Real unit="rad"/>
    </ScalarVariable>
    <!-- 17 -->
    <ScalarVariable name="roll_rate" valueReference="16" description="Mean roll rate over the last communication step" causality="output" variability="continuous" initial="calculated">
      <Real unit="rad/s"/>
    </ScalarVariable>
    <!-- 18 -->
    <ScalarVariable name="pitch_rate" valueReference="17" description="Mean pitch rate over the last communication step" causality="output" variability="continuous" initial="calculated">
      <Real unit="rad/s"/>
    </ScalarVariable>
    <!-- 19 -->
    <ScalarVariable name="yaw_rate" valueReference="18" description="Mean yaw rate over the last communication step" causality="output" variability="continuous" initial="calculated">
      <Real unit="rad/s"/>
    </ScalarVariable>
    <!-- 20 -->
    <ScalarVariable name="power" valueReference="19" description="Propulsion (shaft) power, last internal sub-step" causality="output" variability="continuous" initial="calculated">
      <Real unit="W"/>
    </ScalarVariable>
    <!-- 21 -->
    <ScalarVariable name="energy" valueReference="20" description="Propulsion energy since initialization" causality="output" variability="continuous" initial="calculated">
      <Real unit="J"/>
    </ScalarVariable>
    <!-- 22 -->
    <ScalarVariable name="thrust_ratio" valueReference="21" description="Thrust over weight, last internal sub-step" causality="output" variability="continuous" initial="calculated">
      <Real unit="1"/>
    </ScalarVariable>
    <!-- 23 -->
    <ScalarVariable name="x0" valueReference="22" description="Initial position north" causality="parameter" variability="fixed">
      <Real unit="m" start="0"/>
    </ScalarVariable>
    <!-- 24 -->
    <ScalarVariable name="y0" valueReference="23" description="Initial position east" causality="parameter" variability="fixed">
      <Real unit="m" start="0"/>
    </ScalarVariable>
    <!-- 25 -->
    <ScalarVariable name="z0" valueReference="24" description="Initial position down" causality="parameter" variability="fixed">
      <Real unit="m" start="-10"/>
    </ScalarVariable>
    <!-- 26 -->
    <ScalarVariable name="yaw0" valueReference="25" description="Initial yaw" causality="parameter" variability="fixed">
      <Real unit="rad" start="0"/>
    </ScalarVariable>
    <!-- 27 -->
    <ScalarVariable name="v_max_xy" valueReference="26" description="Horizontal speed limit" causality="parameter" variability="fixed">
      <Real unit="m/s" start="2"/>
    </ScalarVariable>
    <!-- 28 -->
    <ScalarVariable name="v_max_z" valueReference="27" description="Vertical speed limit" causality="parameter" variability="fixed">
      <Real unit="m/s" start="1"/>
    </ScalarVariable>
    <!-- 29 -->
    <ScalarVariable name="a_max_xy" valueReference="28" description="Horizontal acceleration limit" causality="parameter" variability="fixed">
      <Real unit="m/s2" start="2"/>
    </ScalarVariable>
    <!-- 30 -->
    <ScalarVariable name="a_max_z" valueReference="29" description="Vertical acceleration limit (below g)" causality="parameter" variability="fixed">
      <Real unit="m/s2" start="2"/>
    </ScalarVariable>
    <!-- 31 -->
    <ScalarVariable name="yaw_rate_max" valueReference="30" description="Yaw-rate limit" causality="parameter" variability="fixed">
      <Real unit="rad/s" start="1.5707963267948966"/>
    </ScalarVariable>
    <!-- 32 -->
    <ScalarVariable name="k_pos" valueReference="31" description="Position loop gain (P)" causality="parameter" variability="fixed">
      <Real unit="1/s" start="1"/>
    </ScalarVariable>
    <!-- 33 -->
    <ScalarVariable name="k_vel" valueReference="32" description="Velocity loop gain (P)" causality="parameter" variability="fixed">
      <Real unit="1/s" start="4"/>
    </ScalarVariable>
    <!-- 34 -->
    <ScalarVariable name="k_yaw" valueReference="33" description="Yaw loop gain (P)" causality="parameter" variability="fixed">
      <Real unit="1/s" start="2"/>
    </ScalarVariable>
    <!-- 35 -->
    <ScalarVariable name="h_internal" valueReference="34" description="Fixed internal sub-step" causality="parameter" variability="fixed">
      <Real unit="s" start="0.001"/>
    </ScalarVariable>
    <!-- 36 -->
    <ScalarVariable name="mass" valueReference="35" description="Vehicle mass (weight 20 N, Zeng et al. 2019)" causality="parameter" variability="fixed">
      <Real unit="kg" start="2.0394324259558565"/>
    </ScalarVariable>
    <!-- 37 -->
    <ScalarVariable name="air_density" valueReference="36" description="Air density (ISA sea level)" causality="parameter" variability="fixed">
      <Real unit="kg/m3" start="1.225"/>
    </ScalarVariable>
    <!-- 38 -->
    <ScalarVariable name="rotor_radius" valueReference="37" description="Rotor radius R (Zeng et al. 2019)" causality="parameter" variability="fixed">
      <Real unit="m" start="0.4"/>
    </ScalarVariable>
    <!-- 39 -->
    <ScalarVariable name="rotor_solidity" valueReference="38" description="Rotor solidity s (Zeng et al. 2019)" causality="parameter" variability="fixed">
      <Real unit="1" start="0.05"/>
    </ScalarVariable>
    <!-- 40 -->
    <ScalarVariable name="rotor_speed" valueReference="39" description="Blade angular velocity Omega (Zeng et al. 2019)" causality="parameter" variability="fixed">
      <Real unit="rad/s" start="300"/>
    </ScalarVariable>
    <!-- 41 -->
    <ScalarVariable name="profile_drag_coeff" valueReference="40" description="Profile drag coefficient delta (Zeng et al. 2019)" causality="parameter" variability="fixed">
      <Real unit="1" start="0.012"/>
    </ScalarVariable>
    <!-- 42 -->
    <ScalarVariable name="induced_power_factor" valueReference="41" description="Incremental correction factor k of induced power (Zeng et al. 2019)" causality="parameter" variability="fixed">
      <Real unit="1" start="0.1"/>
    </ScalarVariable>
    <!-- 43 -->
    <ScalarVariable name="fuselage_drag_ratio" valueReference="42" description="Fuselage drag ratio d0 (Zeng et al. 2019)" causality="parameter" variability="fixed">
      <Real unit="1" start="0.6"/>
    </ScalarVariable>
    <!-- 44 -->
    <ScalarVariable name="hover_power" valueReference="43" description="Hover power P0 + Pi" causality="calculatedParameter" variability="fixed" initial="calculated">
      <Real unit="W"/>
    </ScalarVariable>
    <!-- 45 -->
    <ScalarVariable name="w_n" valueReference="44" description="Air velocity north at the vehicle (steady wind plus gust; last internal sub-step)" causality="output" variability="continuous" initial="calculated">
      <Real unit="m/s"/>
    </ScalarVariable>
    <!-- 46 -->
    <ScalarVariable name="w_e" valueReference="45" description="Air velocity east at the vehicle (last internal sub-step)" causality="output" variability="continuous" initial="calculated">
      <Real unit="m/s"/>
    </ScalarVariable>
    <!-- 47 -->
    <ScalarVariable name="w_d" valueReference="46" description="Air velocity down at the vehicle (last internal sub-step)" causality="output" variability="continuous" initial="calculated">
      <Real unit="m/s"/>
    </ScalarVariable>
    <!-- 48 -->
    <ScalarVariable name="wind_n" valueReference="47" description="Steady wind north: the air's velocity, not where it blows from" causality="parameter" variability="fixed">
      <Real unit="m/s" start="0"/>
    </ScalarVariable>
    <!-- 49 -->
    <ScalarVariable name="wind_e" valueReference="48" description="Steady wind east" causality="parameter" variability="fixed">
      <Real unit="m/s" start="0"/>
    </ScalarVariable>
    <!-- 50 -->
    <ScalarVariable name="wind_d" valueReference="49" description="Steady wind down" causality="parameter" variability="fixed">
      <Real unit="m/s" start="0"/>
    </ScalarVariable>
    <!-- 51 -->
    <ScalarVariable name="gust_n" valueReference="50" description="Discrete 1-cosine gust amplitude north (peak added to the wind)" causality="parameter" variability="fixed">
      <Real unit="m/s" start="0"/>
    </ScalarVariable>
    <!-- 52 -->
    <ScalarVariable name="gust_e" valueReference="51" description="Discrete 1-cosine gust amplitude east" causality="parameter" variability="fixed">
      <Real unit="m/s" start="0"/>
    </ScalarVariable>
    <!-- 53 -->
    <ScalarVariable name="gust_d" valueReference="52" description="Discrete 1-cosine gust amplitude down" causality="parameter" variability="fixed">
      <Real unit="m/s" start="0"/>
    </ScalarVariable>
    <!-- 54 -->
    <ScalarVariable name="gust_start" valueReference="53" description="Time the (first) gust starts" causality="parameter" variability="fixed">
      <Real unit="s" start="0" min="0"/>
    </ScalarVariable>
    <!-- 55 -->
    <ScalarVariable name="gust_length" valueReference="54" description="Gust gradient time: rise to the peak in gust_length, back to zero in 2 gust_length" causality="parameter" variability="fixed">
      <Real unit="s" start="1" min="0"/>
    </ScalarVariable>
    <!-- 56 -->
    <ScalarVariable name="gust_repeat" valueReference="55" description="Period of repeated gusts (0: one gust)" causality="parameter" variability="fixed">
      <Real unit="s" start="0" min="0"/>
    </ScalarVariable>
    <!-- 57 -->
    <ScalarVariable name="drag_coeff" valueReference="56" description="Horizontal linear rotor drag per unit mass, on the air-relative velocity" causality="parameter" variability="fixed">
      <Real unit="1/s" start="0.4" min="0"/>
    </ScalarVariable>
    <!-- 58 -->
    <ScalarVariable name="thrust_loss" valueReference="57" description="Fraction of the commanded thrust lost by a motor fault, in [0, 1)" causality="parameter" variability="fixed">
      <Real unit="1" start="0" min="0" max="1"/>
    </ScalarVariable>
    <!-- 59 -->
    <ScalarVariable name="thrust_loss_start" valueReference="58" description="Time the thrust loss starts" causality="parameter" variability="fixed">
      <Real unit="s" start="0" min="0"/>
    </ScalarVariable>
    <!-- 60 -->
    <ScalarVariable name="drag_coeff_z" valueReference="59" description="Vertical linear rotor drag per unit mass, on the air-relative velocity" causality="parameter" variability="fixed">
      <Real unit="1/s" start="0.1" min="0"/>
    </ScalarVariable>
  </ModelVariables>
  <ModelStructure>
    <Outputs>
      <Unknown index="5" dependencies=""/>
      <Unknown index="6" dependencies=""/>
      <Unknown index="7" dependencies=""/>
      <Unknown index="8" dependencies=""/>
      <Unknown index="9" dependencies=""/>
      <Unknown index="10" dependencies=""/>
      <Unknown index="11" dependencies=""/>
      <Unknown index="12" dependencies=""/>
      <Unknown index="13" dependencies=""/>
      <Unknown index="14" dependencies=""/>
      <Unknown index="15" dependencies=""/>
      <Unknown index="16" dependencies=""/>
      <Unknown index="17" dependencies=""/>
      <Unknown index="18" dependencies=""/>
      <Unknown index="19" dependencies=""/>
      <Unknown index="20" dependencies=""/>
      <Unknown index="21" dependencies=""/>
      <Unknown index="22" dependencies=""/>
      <Unknown index="45" dependencies=""/>
      <Unknown index="46" dependencies=""/>
      <Unknown index="47" dependencies=""/>
    </Outputs>
    <InitialUnknowns>
      <Unknown index="5"/>
      <Unknown index="6"/>
      <Unknown index="7"/>
      <Unknown index="8"/>
      <Unknown index="9"/>
      <Unknown index="10"/>
      <Unknown index="11"/>
      <Unknown index="12"/>
      <Unknown index="13"/>
      <Unknown index="14"/>
      <Unknown index="15"/>
      <Unknown index="16"/>
      <Unknown index="17"/>
      <Unknown index="18"/>
      <Unknown index="19"/>
      <Unknown index="20"/>
      <Unknown index="21"/>
      <Unknown index="22"/>
      <Unknown index="44"/>
      <Unknown index="45"/>
      <Unknown index="46"/>
      <Unknown index="47"/>
    </InitialUnknowns>
  </ModelStructure>
</fmiModelDescription>
