<?xml version="1.0" encoding="UTF-8"?>

<!-- generated on 2026-12-15 16:34:02.983211 by Eclipse SUMO randomTrips.py v1.28.0
<configuration>
    <net-file value="/tmp/sumo/b5/raw/networks/gen_s0_006/gen_s0_006.net.xml"/>
    <output-trip-file value="/tmp/sumo/b5/raw/networks/gen_s0_006/demand/pedestrians.rou.xml"/>
    <persons value="True"/>
    <prefix value="ped"/>
    <seed value="188"/>
    <max-distance value="600.0"/>
    <end value="315.0"/>
    <period value="6.289 6.35"/>
    <random-depart value="True"/>
</configuration>
-->

<!-- generated on 2026-12-15T16:34:02.875447+00:00 by Eclipse SUMO duarouter 1.28.0
<duarouterConfiguration xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/duarouterConfiguration.xsd">

    <input>
        <net-file value="/tmp/sumo/b5/raw/networks/gen_s0_006/gen_s0_006.net.xml"/>
        <route-files value="/tmp/sumo/b5/raw/networks/gen_s0_006/demand/pedestrians.rou.xml"/>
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
    <person id="ped0" depart="0.01">
        <walk edges="9.207.60 -45.85.73 -45 -62.169.26 -62 -85.80.26 -85 -111.200.76 -111 -114.152.47 -114"/>
    </person>
    <person id="ped1" depart="0.63">
        <walk edges="-104.137.98 106 106.162.45 -140.100.46 -140 252"/>
    </person>
    <person id="ped2" depart="12.00">
        <walk edges="253.161.40 125.132.07 125 -133.68.73 -133"/>
    </person>
    <person id="ped3" depart="18.45">
        <walk edges="45 45.85.73 -62.169.26 -62 -81.125.40 -81 -108.115.20"/>
    </person>
    <person id="ped4" depart="18.65">
        <walk edges="-125.132.07 -133.68.73 -133 -269.117.01 -269 -299.186.50 -299 -300 -300.83.57 436 436.88.00 -460.196.81"/>
    </person>
    <person id="ped5" depart="27.73">
        <walk edges="41.120.80 58 58.191.10 65"/>
    </person>
    <person id="ped6" depart="28.21">
        <walk edges="-43.128.64 -43 41.120.80 41 -60.90.58 -60 -79.135.22 -79"/>
    </person>
    <person id="ped7" depart="52.57">
        <walk edges="431.87.69 447 -310 -310.67.19 -297 -297.184.64 293 293.89.98 298 298.82.63"/>
    </person>
    <person id="ped8" depart="56.36">
        <walk edges="-98 123 123.81.47 249 249.161.59 -252 -252.174.87 253 253.161.40"/>
    </person>
    <person id="ped9" depart="57.61">
        <walk edges="-456 -456.207.58 -436 -436.88.00 -300.83.57 -300 -299 -299.186.50 -269 -269.117.01 -133 -133.68.73 -125.132.07"/>
    </person>
    <person id="ped10" depart="60.52">
        <walk edges="133.68.73 133 104.137.98 104 -106.162.45 -106"/>
    </person>
    <person id="ped11" depart="67.89">
        <walk edges="77.172.36"/>
    </person>
    <person id="ped12" depart="68.38">
        <walk edges="7.56.67 60 60.90.58 -79.135.22 -79 -106.162.45 -106 -140.100.46 -140"/>
    </person>
    <person id="ped13" depart="79.09">
        <walk edges="-314 -314.122.25 -310.67.19 -310 447 431.87.69"/>
    </person>
    <person id="ped14" depart="80.48">
        <walk edges="43 43.128.64 58 58.191.10 71 71.167.15"/>
    </person>
    <person id="ped15" depart="87.28">
        <walk edges="265 133.68.73 133 104.137.98 104 79.135.22 79 60.90.58 60 -41.120.80"/>
    </person>
    <person id="ped16" depart="89.96">
        <walk edges="-265.93.29 133.68.73 133 104.137.98 104 79.135.22 79 60.90.58 60 7.56.67 7 -3.192.86"/>
    </person>
    <person id="ped17" depart="100.36">
        <walk edges="-58 -77.172.36 -77 98 98.126.18 123 123.81.47 249 249.161.59 -252"/>
    </person>
    <person id="ped18" depart="120.65">
        <walk edges="-3.192.86 -9.207.60 -9 -45.85.73 -45 -62.169.26 -62 -81.125.40 -81 -108.115.20 -108"/>
    </person>
    <person id="ped19" depart="121.43">
        <walk edges="-269.117.01 -269 -299.186.50 -299 300.83.57 300 271.73.16"/>
    </person>
    <person id="ped20" depart="121.64">
        <walk edges="265 -269.117.01 -269 -299.186.50 -299"/>
    </person>
    <person id="ped21" depart="129.85">
        <walk edges="-255.127.55 -140 -140.100.46"/>
    </person>
    <person id="ped22" depart="130.70">
        <walk edges="-460 460 436.88.00 436 271.73.16 271 255.127.55 255 -253.161.40 -253"/>
    </person>
    <person id="ped23" depart="141.87">
        <walk edges="58.191.10 -71.167.15 -71 88"/>
    </person>
    <person id="ped24" depart="146.07">
        <walk edges="-3 -3.192.86 7 7.56.67 60 60.90.58 79 79.135.22 104 104.137.98 133 133.68.73 265 265.93.29 297 297.184.64 314"/>
    </person>
    <person id="ped25" depart="146.76">
        <walk edges="-298 -298.82.63 -293 -293.89.98 297 297.184.64 314"/>
    </person>
    <person id="ped26" depart="157.50">
        <walk edges="-60 -65 -65.207.72"/>
    </person>
    <person id="ped27" depart="165.50">
        <walk edges="88 -71 -71.167.15 -58 -58.191.10 -48.96.33 -48"/>
    </person>
    <person id="ped28" depart="166.35">
        <walk edges="265.93.29 265 -269.117.01 -269 -299.186.50 -299 -279 -279.59.87"/>
    </person>
    <person id="ped29" depart="170.00">
        <walk edges="-116 -116.133.65 -90 -90.148.40 88"/>
    </person>
    <person id="ped30" depart="170.10">
        <walk edges="71 71.167.15 -88.180.91 -88"/>
    </person>
    <person id="ped31" depart="173.60">
        <walk edges="-79.135.22 -65 -65.207.72 77 77.172.36 -96.126.75 -96 117"/>
    </person>
    <person id="ped32" depart="187.35">
        <walk edges="-96.126.75 98"/>
    </person>
    <person id="ped33" depart="191.05">
        <walk edges="-255 -271.73.16 -271 -436.88.00 -436 -460.196.81 -460"/>
    </person>
    <person id="ped34" depart="192.05">
        <walk edges="41 41.120.80 48 48.96.33 62 62.169.26 85 85.80.26 88.180.91"/>
    </person>
    <person id="ped35" depart="192.15">
        <walk edges="-114.152.47 -114 96.126.75 96 98 98.126.18 123"/>
    </person>
    <person id="ped36" depart="193.80">
        <walk edges="-111 90.148.40 90 71.167.15 71"/>
    </person>
    <person id="ped37" depart="201.05">
        <walk edges="-96.126.75 -96 -114 -114.152.47 -111 -111.200.76"/>
    </person>
    <person id="ped38" depart="208.65">
        <walk edges="133.68.73 133 125 125.132.07 -253 -253.161.40 252 252.174.87 -249 -249.161.59"/>
    </person>
    <person id="ped39" depart="223.10">
        <walk edges="-41.120.80 -41 -48.96.33 -48 -62.169.26 -62 81"/>
    </person>
    <person id="ped40" depart="238.80">
        <walk edges="-9"/>
    </person>
    <person id="ped41" depart="269.95">
        <walk edges="71 -77.172.36 -77 98 98.126.18 119 -247"/>
    </person>
    <person id="ped42" depart="279.55">
        <walk edges="79 -60 -60.90.58 41 41.120.80 -48.96.33 -48 -62.169.26 -62 -81.125.40 -81 -108.115.20"/>
    </person>
    <person id="ped43" depart="281.30">
        <walk edges="436 271.73.16 271 -255 -255.127.55 252 252.174.87 -249"/>
    </person>
    <person id="ped44" depart="283.20">
        <walk edges="5 -7.56.67 -7 -41.120.80 -41 43.128.64"/>
    </person>
    <person id="ped45" depart="285.85">
        <walk edges="-140.100.46 -106 -106.162.45 -79 -79.135.22 -60 -60.90.58 41 41.120.80 -58.191.10"/>
    </person>
    <person id="ped46" depart="289.20">
        <walk edges="-81.125.40 -62 -62.169.26 -48"/>
    </person>
    <person id="ped47" depart="301.35">
        <walk edges="249.161.59 252.174.87 252 -255.127.55 -255 -279.59.87 -279"/>
    </person>
    <person id="ped48" depart="301.80">
        <walk edges="-71 -71.167.15 65 65.207.72 -79.135.22 -79 -106.162.45"/>
    </person>
    <person id="ped49" depart="302.05">
        <walk edges="247 -123 -123.81.47 -98 -98.126.18 96 96.126.75 114.152.47 114 111.200.76 111 88.180.91"/>
    </person>
    <person id="ped50" depart="309.90">
        <walk edges="90.148.40 114 114.152.47 96.126.75 96 -98.126.18 -98 -123.81.47 -123 -249.161.59"/>
    </person>
</routes>
