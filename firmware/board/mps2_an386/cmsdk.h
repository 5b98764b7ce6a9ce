/* The registers of the mps2-an386 this firmware touches: SysTick, the NVIC and the CMSDK
 * APB UART0 (ARM DDI 0479, Cortex-M System Design Kit; QEMU's hw/char/cmsdk-apb-uart.c). */
#ifndef CMSDK_H
#define CMSDK_H

#include <stdint.h>

#define REG(addr) (*(volatile uint32_t *)(addr))

#define SYST_CSR REG(0xE000E010u)
#define SYST_RVR REG(0xE000E014u)
#define SYST_CVR REG(0xE000E018u)
#define SYST_CSR_ENABLE 1u
#define SYST_CSR_TICKINT 2u
#define SYST_CSR_CLKSOURCE 4u /* the processor clock */
#define SCB_ICSR REG(0xE000ED04u)
#define SCB_ICSR_PENDSTSET (1u << 26)
#define SCB_SHPR3 REG(0xE000ED20u) /* bits 31..24: SysTick's priority */
#define NVIC_ISER0 REG(0xE000E100u)
#define NVIC_IPR(n) (*(volatile uint8_t *)(0xE000E400u + (n)))

#define UART0_BASE 0x40004000u
#define UART_DATA REG(UART0_BASE + 0x00u)
#define UART_STATE REG(UART0_BASE + 0x04u)
#define UART_CTRL REG(UART0_BASE + 0x08u)
#define UART_INTCLEAR REG(UART0_BASE + 0x0Cu)
#define UART_BAUDDIV REG(UART0_BASE + 0x10u)
#define UART_STATE_TXFULL 1u
#define UART_STATE_RXFULL 2u
#define UART_CTRL_TX_EN 1u
#define UART_CTRL_RX_EN 2u
#define UART_CTRL_TX_INTEN 4u
#define UART_CTRL_RX_INTEN 8u
#define UART_INT_TX 1u
#define UART_INT_RX 2u
#define UART0_RX_IRQ 0u
#define UART0_TX_IRQ 1u

#define SYSCLK_HZ 25000000u /* the an386's FPGA clock (QEMU: SYSCLK_FRQ) */

#endif /* CMSDK_H */
