<?xml version="1.0" encoding="UTF-8"?>
<!-- A hand-made two-pipe storm network near the prototype trench: the utilities fuzz seed. -->
<LandXML xmlns="http://www.landxml.org/schema/LandXML-1.2" version="1.2">
  <Units>
    <Metric linearUnit="meter" areaUnit="squareMeter" volumeUnit="cubicMeter" angularUnit="radians" directionUnit="radians" diameterUnit="millimeter"/>
  </Units>
  <PipeNetworks name="site">
    <PipeNetwork name="storm-1" pipeNetType="storm">
      <Structs>
        <Struct name="MH1" elevRim="0.5" elevSump="-2.0">
          <Center>4.0 -2.0</Center>
          <CircStruct diameter="1000"/>
          <Invert elev="-1.8" flowDir="out" refPipe="P1"/>
        </Struct>
        <Struct name="MH2" elevRim="0.5" elevSump="-2.2">
          <Center>12.0 3.0</Center>
          <Invert elev="-1.9" flowDir="in" refPipe="P1"/>
          <Invert elev="-1.95" flowDir="out" refPipe="P2"/>
        </Struct>
        <Struct name="MH3">
          <Center>20.0 3.0 0.4</Center>
        </Struct>
      </Structs>
      <Pipes>
        <Pipe name="P1" refStart="MH1" refEnd="MH2">
          <CircPipe diameter="300"/>
        </Pipe>
        <Pipe name="P2" refStart="MH2" refEnd="MH3" elevEnd="-2.05">
          <EggPipe height="400" span="300"/>
        </Pipe>
      </Pipes>
    </PipeNetwork>
    <PipeNetwork name="gas" pipeNetType="gas">
      <Structs>
        <Struct name="G1"><Center>10.0 -5.0</Center></Struct>
        <Struct name="G2"><Center>10.0 25.0</Center></Struct>
      </Structs>
      <Pipes>
        <Pipe name="GP" refStart="G1" refEnd="G2" elevStart="-0.9" elevEnd="-0.95">
          <RectPipe height="100" width="100"/>
        </Pipe>
      </Pipes>
    </PipeNetwork>
  </PipeNetworks>
</LandXML>
