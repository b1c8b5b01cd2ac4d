<?xml version="1.0" encoding="utf-8"?>
<!-- ESI (EtherCAT Slave Information, ETG.2000) of the simulated EtherCAT servo-valve amplifier
     of ehs-bench's segment (sim_target/ethercat). Its process data are the CiA 408 objects of
     the bench's amplifier EDS (ehs_valve.eds): control word 0x6040 and set-point 0x6300:1 out,
     status word 0x2041, actual value 0x6301:1 and frame counter 0x2102 in; the same CoE
     object model over EtherCAT as over CAN, so the device is described once.
     Vendor id 0x00EB5000 is FICTITIOUS (not assigned by the ETG); no real device has it.
     A CoE mailbox as real CoE slaves have it: SM0 MBoxOut at 0x1000 and SM1 MBoxIn at 0x1080,
     128 bytes each, SDO up- and download only (the emulator passes the SDOs to the device's
     CANopen twin: the same parameters by SDO as over CAN); no SDO information, no PDO
     assignment or configuration, no complete access. The process data is fixed (Fixed="1"):
     outputs on SM2 at 0x1100, inputs on SM3 at 0x1180. -->
<EtherCATInfo Version="1.6">
  <Vendor>
    <Id>#x00EB5000</Id>
    <Name>ehs-bench simulation (fictitious vendor)</Name>
  </Vendor>
  <Descriptions>
    <Groups>
      <Group>
        <Type>EhsSimValve</Type>
        <Name LcId="1033">ehs-bench simulated servo-valve amplifiers</Name>
      </Group>
    </Groups>
    <Devices>
      <Device Physics="YY">
        <Type ProductCode="#x00000408" RevisionNo="#x00010000">EHS-SIM-VALVE</Type>
        <Name LcId="1033">EHS-SIM-VALVE servo-valve amplifier (CiA 408 process data)</Name>
        <GroupType>EhsSimValve</GroupType>
        <Fmmu>Outputs</Fmmu>
        <Fmmu>Inputs</Fmmu>
        <Sm ControlByte="#x26" DefaultSize="128" StartAddress="#x1000" Enable="1">MBoxOut</Sm>
        <Sm ControlByte="#x22" DefaultSize="128" StartAddress="#x1080" Enable="1">MBoxIn</Sm>
        <Sm ControlByte="#x64" DefaultSize="4" StartAddress="#x1100" Enable="1">Outputs</Sm>
        <Sm ControlByte="#x20" DefaultSize="5" StartAddress="#x1180" Enable="1">Inputs</Sm>
        <RxPdo Fixed="1" Sm="2">
          <Index>#x1600</Index>
          <Name>Set-point</Name>
          <Entry><Index>#x6040</Index><SubIndex>0</SubIndex><BitLen>16</BitLen><Name>Control word</Name><DataType>UINT</DataType></Entry>
          <Entry><Index>#x6300</Index><SubIndex>1</SubIndex><BitLen>16</BitLen><Name>Set-point</Name><DataType>INT</DataType></Entry>
        </RxPdo>
        <TxPdo Fixed="1" Sm="3">
          <Index>#x1A00</Index>
          <Name>Status</Name>
          <Entry><Index>#x2041</Index><SubIndex>0</SubIndex><BitLen>16</BitLen><Name>Status word</Name><DataType>UINT</DataType></Entry>
          <Entry><Index>#x6301</Index><SubIndex>1</SubIndex><BitLen>16</BitLen><Name>Actual value</Name><DataType>INT</DataType></Entry>
          <Entry><Index>#x2102</Index><SubIndex>0</SubIndex><BitLen>8</BitLen><Name>Frame counter</Name><DataType>USINT</DataType></Entry>
        </TxPdo>
        <Mailbox DataLinkLayer="true">
          <CoE SdoInfo="false" PdoAssign="false" PdoConfig="false" PdoUpload="false" CompleteAccess="false"/>
        </Mailbox>
        <Eeprom>
          <ByteSize>2048</ByteSize>
          <ConfigData>0500000000000000</ConfigData>
        </Eeprom>
      </Device>
    </Devices>
  </Descriptions>
</EtherCATInfo>
