<?xml version="1.0" encoding="utf-8"?>
<!-- ESI (EtherCAT Slave Information, ETG.2000) of the simulated 1-channel analog output
     terminal of ehs-bench's EtherCAT segment (sim_target/ethercat): the servo-valve current
     command, a signed 16-bit raw value. Vendor id 0x00EB5000 is FICTITIOUS (not assigned by
     the ETG); no real device has it. No mailbox: fixed process data on SM0 at 0x1000. -->
<EtherCATInfo Version="1.6">
  <Vendor>
    <Id>#x00EB5000</Id>
    <Name>ehs-bench simulation (fictitious vendor)</Name>
  </Vendor>
  <Descriptions>
    <Groups>
      <Group>
        <Type>EhsSimAnaOut</Type>
        <Name LcId="1033">ehs-bench simulated analog outputs</Name>
      </Group>
    </Groups>
    <Devices>
      <Device Physics="YY">
        <Type ProductCode="#x00000A01" RevisionNo="#x00010000">EHS-SIM-AO1</Type>
        <Name LcId="1033">EHS-SIM-AO1 1Ch analog current output INT16 (servo-valve current)</Name>
        <GroupType>EhsSimAnaOut</GroupType>
        <Fmmu>Outputs</Fmmu>
        <Sm ControlByte="#x64" DefaultSize="2" StartAddress="#x1000" Enable="1">Outputs</Sm>
        <RxPdo Fixed="1" Sm="0">
          <Index>#x1600</Index>
          <Name>AO Ch1 valve current</Name>
          <Entry><Index>#x7000</Index><SubIndex>17</SubIndex><BitLen>16</BitLen><Name>Value</Name><DataType>INT</DataType></Entry>
        </RxPdo>
        <Eeprom>
          <ByteSize>2048</ByteSize>
          <ConfigData>0500000000000000</ConfigData>
        </Eeprom>
      </Device>
    </Devices>
  </Descriptions>
</EtherCATInfo>
