#ifndef SOFTBEND_CRC16_H
#define SOFTBEND_CRC16_H
#include <stdint.h>
#define CRC16_INIT 0xFFFFU
/* CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, no reflection, no xorout. */
uint16_t crc16_update(uint16_t crc, uint8_t byte);
uint16_t crc16(const void *data, uint16_t n);
#endif
