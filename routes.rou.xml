<?xml version="1.0" encoding="UTF-8"?>

<!-- generated on 2026-12-15T17:31:00.896779+00:00 by Eclipse SUMO duarouter 1.28.0
<duarouterConfiguration xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/duarouterConfiguration.xsd">

    <input>
        <net-file value="/tmp/pytest-of-root/pytest-163/raw0/legacy/networks/gen_s3_000/gen_s3_000.net.xml"/>
        <route-files value="/tmp/pytest-of-root/pytest-163/raw0/legacy/networks/gen_s3_000/demand/pedestrians.rou.xml"/>
    </input>

    <output>
        <output-file value="routes.rou.xml"/>
        <alternatives-output value="NUL"/>
    </output>

    <report>
        <no-warnings value="true"/>
        <ignore-errors value="true"/>
        <no-step-log value="true"/>
    </report>

</duarouterConfiguration>
-->

<routes xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/routes_file.xsd">
    <person id="ped0" depart="17.46">
        <walk edges="156.73.81 156 111_ring2 111_ring1 112.132.26 112 -110.82.44 -110 117 117.107.91 161"/>
    </person>
    <person id="ped1" depart="44.20">
        <walk edges="-189.81.64 -138 -138.61.26 111_ring0 -112 -112.132.26 -105 -105.80.88 -56 -56.111.37 74"/>
    </person>
    <person id="ped2" depart="44.90">
        <walk edges="-124.134.28 -124"/>
    </person>
    <person id="ped3" depart="58.57">
        <walk edges="-156.73.81 156 156.73.81"/>
    </person>
    <person id="ped4" depart="76.07">
        <walk edges="112.132.26 112 -105 -105.80.88 -56"/>
    </person>
    <person id="ped5" depart="94.66">
        <walk edges="138.61.26 138 111_ring0 -112 -112.132.26 110 110.82.44 117 117.107.91 161 161.135.77"/>
    </person>
    <person id="ped6" depart="104.00">
        <walk edges="205 175.96.32 175 -171.64.85"/>
    </person>
    <person id="ped7" depart="129.46">
        <walk edges="56.111.37 56 53.143.25 53 -13"/>
    </person>
</routes>
