<?xml version="1.0" encoding="utf-8"?>
<!-- ESI (EtherCAT Slave Information, ETG.2000) of the simulated EtherCAT transducer of
     ehs-bench's segment (sim_target/ethercat): one slave per transducer (LVDT, pressures, load
     cell). Its process data are the objects of the bench's transducer EDS (ehs_sensor.eds):
     the same CoE object model over EtherCAT as over CAN, so the device is described once.
     Vendor id 0x00EB5000 is FICTITIOUS (not assigned by the ETG); no real device has it.
     A CoE mailbox as real CoE slaves have it: SM0 MBoxOut at 0x1000 and SM1 MBoxIn at 0x1080,
     128 bytes each, SDO up- and download only (the emulator passes the SDOs to the device's
     CANopen twin: the same parameters by SDO as over CAN); no SDO information, no PDO
     assignment or configuration, no complete access. The process data is fixed (Fixed="1"):
     SM2 outputs at 0x1100 (none: a transducer takes no outputs), SM3 inputs at 0x1180. -->
<EtherCATInfo Version="1.6">
  <Vendor>
    <Id>#x00EB5000</Id>
    <Name>ehs-bench simulation (fictitious vendor)</Name>
  </Vendor>
  <Descriptions>
    <Groups>
      <Group>
        <Type>EhsSimSensor</Type>
        <Name LcId="1033">ehs-bench simulated transducers</Name>
      </Group>
    </Groups>
    <Devices>
      <Device Physics="YY">
        <Type ProductCode="#x00000B01" RevisionNo="#x00010000">EHS-SIM-SENSOR</Type>
        <Name LcId="1033">EHS-SIM-SENSOR transducer (counts INT32, status, counter)</Name>
        <GroupType>EhsSimSensor</GroupType>
        <Fmmu>Inputs</Fmmu>
        <Sm ControlByte="#x26" DefaultSize="128" StartAddress="#x1000" Enable="1">MBoxOut</Sm>
        <Sm ControlByte="#x22" DefaultSize="128" StartAddress="#x1080" Enable="1">MBoxIn</Sm>
        <Sm ControlByte="#x64" DefaultSize="0" StartAddress="#x1100" Enable="0">Outputs</Sm>
        <Sm ControlByte="#x20" DefaultSize="6" StartAddress="#x1180" Enable="1">Inputs</Sm>
        <TxPdo Fixed="1" Sm="3">
          <Index>#x1A00</Index>
          <Name>Process value</Name>
          <Entry><Index>#x2100</Index><SubIndex>0</SubIndex><BitLen>32</BitLen><Name>Raw counts</Name><DataType>DINT</DataType></Entry>
          <Entry><Index>#x2101</Index><SubIndex>0</SubIndex><BitLen>8</BitLen><Name>Status</Name><DataType>USINT</DataType></Entry>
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
