package dualarm.client;

import java.nio.ByteBuffer;
import java.nio.ByteOrder;

/**
 * The server's side of the wire format, for tests only: StateCommand encoding (to build the
 * worked example and forged answers), and small helpers.
 */
final class TestCodec {
    private TestCodec() {
    }

    /** A StateCommand's fields, as the server would fill them. */
    static final class Cmd {
        int version = 2;
        int arm;
        long seq;
        long epoch;
        double t;
        double d;
        double dc;
        double df;
        double kl;
        double kr;
        double tEcho;
        long seqLeft;
        long seqRight;
        long tick;
        int pairLeft = -1;
        int pairRight = -1;
        int state;
        int fault;
        int trigger;
        double[] fl = {0.0, 0.0, 0.0};
        double[] fr = {0.0, 0.0, 0.0};
        int flags;
        int reserved;
        int reserved2;
        int elementLeft;
        int elementRight;
        int reserved3;

        Cmd copy() {
            Cmd c = new Cmd();
            c.version = version;
            c.arm = arm;
            c.seq = seq;
            c.epoch = epoch;
            c.t = t;
            c.d = d;
            c.dc = dc;
            c.df = df;
            c.kl = kl;
            c.kr = kr;
            c.tEcho = tEcho;
            c.seqLeft = seqLeft;
            c.seqRight = seqRight;
            c.tick = tick;
            c.pairLeft = pairLeft;
            c.pairRight = pairRight;
            c.state = state;
            c.fault = fault;
            c.trigger = trigger;
            c.fl = fl.clone();
            c.fr = fr.clone();
            c.flags = flags;
            c.reserved = reserved;
            c.reserved2 = reserved2;
            c.elementLeft = elementLeft;
            c.elementRight = elementRight;
            c.reserved3 = reserved3;
            return c;
        }
    }

    /** The fields of a decoded command (to forge variants of it). */
    static Cmd fields(StateCommand m) {
        Cmd c = new Cmd();
        c.version = m.version();
        c.arm = m.arm().id();
        c.seq = m.seq();
        c.epoch = m.epoch();
        c.t = m.t();
        c.d = m.distance();
        c.dc = m.clearance();
        c.df = m.threshold();
        c.kl = m.stiffnessLeft();
        c.kr = m.stiffnessRight();
        c.tEcho = m.tEcho();
        c.seqLeft = m.seqLeft();
        c.seqRight = m.seqRight();
        c.tick = m.tick();
        c.pairLeft = m.pairLeft();
        c.pairRight = m.pairRight();
        c.state = m.state();
        c.fault = m.fault();
        c.trigger = m.trigger();
        c.fl = m.forceLeft();
        c.fr = m.forceRight();
        if (m.hasElements()) {
            c.flags = Codec.FLAG_ELEMENTS;
            c.elementLeft = m.elementLeft();
            c.elementRight = m.elementRight();
        }
        return c;
    }

    /** Encode a StateCommand sealed with {@code key} (version 2) or a CRC (key null: version 1). */
    static byte[] encode(Cmd c, byte[] key) {
        Codec sealer = new Codec(Arm.ofId(c.arm == 1 ? 1 : 0), key);
        byte[] buf = new byte[Codec.STATE_COMMAND_SIZE_V2];
        ByteBuffer b = ByteBuffer.wrap(buf).order(ByteOrder.LITTLE_ENDIAN);
        b.put(Codec.MAGIC);
        b.put((byte) (key == null ? 1 : 2));
        b.put((byte) Codec.TYPE_STATE_COMMAND);
        b.put((byte) c.arm);
        b.put((byte) c.flags);
        b.putLong(c.seq);
        b.putInt((int) c.epoch);
        b.putInt(c.reserved);
        b.putDouble(c.t);
        b.putDouble(c.d);
        b.putDouble(c.dc);
        b.putDouble(c.df);
        b.putDouble(c.kl);
        b.putDouble(c.kr);
        b.putDouble(c.tEcho);
        b.putLong(c.seqLeft);
        b.putLong(c.seqRight);
        b.putLong(c.tick);
        b.put((byte) c.pairLeft);
        b.put((byte) c.pairRight);
        b.put((byte) c.state);
        b.put((byte) c.fault);
        b.put((byte) c.trigger);
        b.put((byte) (c.reserved2 | c.elementLeft));   // byte 109: the left element (flag bit 2)
        b.put((byte) c.elementRight);
        b.put((byte) c.reserved3);
        if (key != null) {
            for (double x : c.fl) {
                b.putDouble(x);
            }
            for (double x : c.fr) {
                b.putDouble(x);
            }
        }
        int n = sealer.seal(buf, b.position());
        byte[] out = new byte[n];
        System.arraycopy(buf, 0, out, 0, n);
        return out;
    }

    static byte[] hex(String s) {
        String t = s.replace(" ", "").replace("\n", "");
        byte[] out = new byte[t.length() / 2];
        for (int i = 0; i < out.length; i++) {
            out[i] = (byte) Integer.parseInt(t.substring(2 * i, 2 * i + 2), 16);
        }
        return out;
    }

    static String hex(byte[] b, int n) {
        StringBuilder sb = new StringBuilder(2 * n);
        for (int i = 0; i < n; i++) {
            sb.append(String.format("%02x", b[i] & 0xFF));
        }
        return sb.toString();
    }

    static String hex(byte[] b) {
        return hex(b, b.length);
    }

    /** Bytes 0, 1, ..., n-1 offset by {@code first}: the worked example's keys. */
    static byte[] counting(int first, int n) {
        byte[] k = new byte[n];
        for (int i = 0; i < n; i++) {
            k[i] = (byte) (first + i);
        }
        return k;
    }

    /** Re-seal a (modified) JointState or StateCommand in place with {@code key}. */
    static byte[] reseal(byte[] data, int bodyLen, Arm arm, byte[] key) {
        byte[] out = data.clone();
        new Codec(arm, key).seal(out, bodyLen);
        return out;
    }
}
